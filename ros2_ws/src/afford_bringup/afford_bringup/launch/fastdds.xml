<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS profile of the node processes `afford team` starts (launch/processes.py sets
     FASTRTPS_DEFAULT_PROFILES_FILE to this file unless the environment already names one).
     A participant that stops announcing itself for 5 s is taken for dead: a robot whose
     process was killed leaves its teammates' graph within about 5 s instead of Fast DDS's
     default 20 s, and they drop it from their team (docs/faults.md). A reliable writer
     announces what it holds every 200 ms (default 3 s), so a sample lost on a loaded
     machine is resent within a lockstep deadline (1 s) rather than after it. Fast DDS's own
     log lines (such as RTPS_TRANSPORT_SHM errors about other processes' segments in /dev/shm,
     which it works around by taking another port) are not printed: name a profile of your
     own in FASTRTPS_DEFAULT_PROFILES_FILE to see them. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="afford_node" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>5</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="afford_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>200000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
  <log>
    <use_default>FALSE</use_default>
  </log>
</dds>
