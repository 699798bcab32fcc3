<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The fleet's Fast DDS profile: run_fleet.py loads it in every node process
  (FASTRTPS_DEFAULT_PROFILES_FILE) unless the environment names another file.

  Why: the lockstep tick needs every reliable sample of the tick, and Fast DDS repairs a lost
  one only when the writer's next heartbeat makes the reader ask for it again.  The default
  heartbeat period is 3 s, so on a link that drops one packet in twenty the repair of a single
  sample could take longer than a tick's whole budget.  Writers here send a heartbeat every
  50 ms while samples are unacknowledged and answer a negative acknowledgement at once;
  readers answer a heartbeat at once.  Nothing else changes: ROS QoS (reliability, durability,
  history, depth) still comes from the nodes (uav_msgs_py.qos) and overrides what a profile
  would set for it, so the topics keep the contracts that rosbag2 and the stock ros2 tools see.

  Participants announce themselves every 0.5 s instead of every 3 s.  The fleet's processes
  start together and take a second or two of CPU each to import and build their planners, so
  some participant's first announcements reach ports where nobody listens yet; it was then
  found only at its next periodic announcement, and the quick start's fleet stood ready after
  4.8-5.2 s instead of 3.3-4.0 s (measured).  Six participants announcing twice a second are
  a few hundred bytes a second.  run_fleet.py's own participant (its Launcher) announces every
  50 ms instead (fleet_launch.supervise.LAUNCHER_ANNOUNCE_S): it joins before the node processes,
  which found it only at its next announcement, often in the middle of the loop, where opening its
  idle shared-memory ports could hold a tick up for 333 ms (eProsima/Fast-DDS#6535).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="fleet_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="fleet_writer" is_default_profile="true">
    <times>
      <initialHeartbeatDelay><sec>0</sec><nanosec>5000000</nanosec></initialHeartbeatDelay>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      <nackSupressionDuration><sec>0</sec><nanosec>0</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
  <data_reader profile_name="fleet_reader" is_default_profile="true">
    <times>
      <initialAcknackDelay><sec>0</sec><nanosec>5000000</nanosec></initialAcknackDelay>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
