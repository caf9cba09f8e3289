<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the kitetrack sim graph. kite-fly points its node processes at it
  (FASTRTPS_DEFAULT_PROFILES_FILE, unless the environment names another file); see
  docs/ros.md, "Fast DDS profile". rmw_fastrtps still applies every ROS QoS of the
  contract (RELIABLE, keep-last depth, VOLATILE: RMW_FASTRTPS_USE_QOS_FROM_XML stays
  unset), so this changes timing details of the reliable protocol, not what is delivered.

  nackSupressionDuration: after a reliable writer sends a sample to a reader it marks it
  "underway" and starts this timer; when it expires the sample counts as unacknowledged
  (repairable on a NACK). With the default of 0 every write woke the writer's event thread
  once per matched reader (~18 wake-ups per lockstep instant in kite-sensors, each one
  preempting the publishing thread). 20 ms: one wake-up per 20 ms per reader. Samples are
  still resent when a reader NACKs them (after the next heartbeat); only a NACK arriving
  within 20 ms of the original send is ignored, as it would be in flight anyway.

  Participant discovery (thirteenth session): the node processes start one after another
  over ~1 s (imports, the plant's compiled kernels). With Fast DDS's default of 5 initial
  announcements 100 ms apart, then one every 3 s, a participant that missed another's first
  announcements waited for the next periodic one, and the graph took 5.3-5.7 s to come up in
  a 5-s run. 20 announcements 50 ms apart, then one a second: 3.2-4.3 s (docs/performance.md).
  Discovery traffic only; the lease duration (20 s) and every QoS stay as they were.

  Announcements every 0.2 s (seventeenth session; they were every second): a participant
  that has found another learns its endpoints when the other announces itself, so kite-fly's
  check for another graph in its domain (ros_fly.DOMAIN_CHECK_S) found a flying graph
  0.1-1.2 s after its own participant existed, and a 0.5-s check missed one in CI; now
  0.0-0.5 s. Five participants announcing five times a second are ~25 small packets a second
  on the loopback.

  heartbeatPeriod 0.1 s (eighteenth session; Fast DDS's default is 3 s): a reader
  acknowledges what it has received when the writer's heartbeat asks it to, so a writer
  waiting for its samples to be acknowledged (kite-plant before it exits, publishers'
  wait_for_all_acked) waited for the next periodic heartbeat. kite-plant gives its last
  messages 1 s in all and ran out of it in every run (sim/state was never acknowledged in
  time): each ROS run ended 1 s later than it needed to. Now 0.04-0.1 s. A writer sends
  periodic heartbeats only while it has samples not yet acknowledged, so once they are in it
  is silent again.

  Readers' heartbeatResponseDelay 0 (twenty-first session; Fast DDS's default is 5 ms): at
  each instant where sets are released kite-plant waits until every reliable reader of
  /clock has acknowledged that instant's /clock, before it publishes sim/state (DDS does not
  order two writers' samples at one reader, and under load kite-controller took sets before
  their instant's /clock: docs/ros.md, "An answer on an older clock"). A reader sends that
  acknowledgement when a heartbeat asks for it, and with the default it waited 5 ms first:
  the wait cost 5.2 ms a sample and the 60-s run fell from ~45x to 12x real time. With 0 it
  costs 0.17 ms on average (the /clock went out before the integration step).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="kitetrack_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period>
                <sec>0</sec>
                <nanosec>50000000</nanosec>
              </period>
            </initialAnnouncements>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>200000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="kitetrack_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
        <nackSupressionDuration>
          <sec>0</sec>
          <nanosec>20000000</nanosec>
        </nackSupressionDuration>
      </times>
    </data_writer>
    <data_reader profile_name="kitetrack_reader" is_default_profile="true">
      <times>
        <heartbeatResponseDelay>
          <sec>0</sec>
          <nanosec>0</nanosec>
        </heartbeatResponseDelay>
      </times>
    </data_reader>
  </profiles>
</dds>
