<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant discovery for the stack's node processes: each participant
  announces itself every 0.1 s instead of Fast DDS's default 3 s.

  Why: a participant that joins a running graph (a restarted node, a second
  plant or controller, the robot's application) learns of an existing participant
  only from that participant's next announcement, and the existing one learns of
  the newcomer's endpoints only after that. With the default period, a restart was
  followed, and an intruder reported, up to 3 s late; each node of the graph heard
  the newcomer at a different moment within those 3 s.

  Every node process takes this file as its Fast DDS default profile unless
  FASTRTPS_DEFAULT_PROFILES_FILE names another one (sea_control.processes.
  discovery_profile, called by the node runner before rclpy.init). Transports are
  Fast DDS's defaults (shared memory and UDP).

  Lease 1.5 s (Fast DDS's default: 20 s): a participant that stops announcing (a
  SIGKILLed process) is dropped by the others 1.5 s after its last announcement.
  Why: a shared-memory reader that dies stays matched until then, and once Fast
  DDS's shared-memory watchdog has declared its port dead (about 2 s after the
  kill with the 1 s port health check, its default) each publish of a writer to
  it cost about ten times as much, and with every node of the loop publishing to
  the dead recorder the loop lost its timing (docs/safety.md, recorder_kill). The
  lease is 15 announcement periods: a node held up for 1 s (a SIGSTOP, a starved
  host) is not dropped. The nodes judge a silent input by their own timeouts, not
  by the lease. The figures: docs/real-time.md ("Discovery"),
  results/discovery.json.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="sea_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration>
              <sec>1</sec>
              <nanosec>500000000</nanosec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>100000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
