<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of a process of several nodes that hand their control messages
  to each other themselves (sea_control.nodes.intra; python -m sea_control.nodes.group,
  the robot layout): config/fastdds_discovery.xml (announcements every 0.1 s, lease
  1.5 s; the same values, which tests/test_process_groups.py holds equal) with
  fastdds.ignore_local_endpoints: the process's DDS readers do not match its own
  writers.
  Why: a message the process publishes on DDS for a subscriber outside it (the
  recorder, a tool) otherwise comes back to each of the process's own readers of
  the topic as a DDS sample, taken and deserialised by the executor only to be
  dropped (three state readers and a command reader in one actuator's process).
  The figure: docs/real-time.md ("The robot layout").
  Chosen by processes.discovery_profile(local_delivery=True) when local delivery is
  on (SEA_INTRA, default on); with it off the nodes of one process talk over DDS
  and need those matches, so this profile is not used. A profile exported in
  FASTRTPS_DEFAULT_PROFILES_FILE is used as it is, and intra reads from it whether
  the process's own endpoints match (processes.ignores_local_endpoints).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="sea_local_delivery" is_default_profile="true">
      <rtps>
        <propertiesPolicy>
          <properties>
            <property>
              <name>fastdds.ignore_local_endpoints</name>
              <value>true</value>
            </property>
          </properties>
        </propertiesPolicy>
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
