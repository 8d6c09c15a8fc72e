<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for a graph whose nodes all run on one host (bringup
  dds-profile option; or FASTRTPS_DEFAULT_PROFILES_FILE=<this file> for ros2 run):
  shared memory only, no UDP, for discovery and data alike. Fast DDS's default
  already prefers shared memory between processes of one host, but keeps UDP
  beside it (every participant also opens and polls UDP sockets, and discovery
  goes over UDP); this profile drops UDP. Data-sharing (zero copy) needs bounded
  types, which ours are not (strings: frame_id, controller_id, mode).
  What it changed here: docs/real-time.md (bench-ros, cuts.shm).
  Not for a graph that spans hosts (or containers without a shared /dev/shm).
  Participant discovery as config/fastdds_discovery.xml (announcements every
  0.1 s, lease 1.5 s), which a file given in its place must say again: Fast DDS
  takes one default profile.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>shm_one_host</transport_id>
        <type>SHM</type>
        <segment_size>1048576</segment_size>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="sea_one_host" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>shm_one_host</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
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
