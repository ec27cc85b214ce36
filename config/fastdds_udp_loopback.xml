<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS over UDP on the loopback interface only: no shared memory.

  For nodes on one host that a supervisor may SIGKILL and restart.  This Fast DDS (2.14) can
  wedge a participant that sends to the shared-memory port of a peer SIGKILLed in the middle
  of a message: nothing that participant sends goes out again.  Use with
      FASTRTPS_DEFAULT_PROFILES_FILE=<this file> ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
  (the LOCALHOST range makes rmw_fastrtps set its own transports, shared memory included;
  the whitelist below keeps the traffic on this host all the same).  See docs/robustness.md.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>k4_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="k4_udp_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>k4_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
