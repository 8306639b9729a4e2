<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for plant (robot) and controller on two hosts: UDPv4 only, discovery by
  initial peers.

  Use: on BOTH machines, with the two addresses below replaced by the robot computer's and
  the controller computer's,
      export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_two_hosts.xml   (Fast DDS 2.x, Jazzy)
      export FASTDDS_DEFAULT_PROFILES_FILE=$FASTRTPS_DEFAULT_PROFILES_FILE  (Fast DDS 3.x reads this)
      export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET   (LOCALHOST, the package's test default,
                                                     would keep discovery on this machine)
      export ROS_DOMAIN_ID=<the same number on both>
  The Fast DDS 2.14.5 of the pip wheels reads only FASTRTPS_DEFAULT_PROFILES_FILE (the other
  name is not in its library); setting both is harmless.

  Transport: one UDPv4 transport and useBuiltinTransports=false, so Fast DDS creates no
  shared-memory transport (its default pairs SHM with UDPv4). Across real machines SHM is
  never used anyway; on one machine split by network namespaces (scripts/two_hosts) it would
  carry the traffic past the link under test, because /dev/shm is shared.

  Discovery: the SIMPLE protocol, with both hosts' addresses as initial peers, so each
  participant sends its announcements by unicast to every participant index 0-9 (the
  transport's maxInitialPeersRange) on both hosts, its own included (the plant and a
  recorder on one host find each other that way). Multicast discovery stays on, as a
  bonus where the network carries it; scripts/two_hosts turns multicast off on its links
  so that the measurement shows the initial peers alone suffice. Chosen over a Discovery
  Server: no third process, no single point of failure between the robot and its
  controller, and nothing to start first; a fixed pair of machines is what initial peers
  are for. The addresses here are the ones scripts/two_hosts gives its two namespaces.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
    <transport_descriptors>
        <transport_descriptor>
            <transport_id>adaptive_tracker_udpv4</transport_id>
            <type>UDPv4</type>
            <maxInitialPeersRange>10</maxInitialPeersRange>
        </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="adaptive_tracker_two_hosts" is_default_profile="true">
        <rtps>
            <userTransports>
                <transport_id>adaptive_tracker_udpv4</transport_id>
            </userTransports>
            <useBuiltinTransports>false</useBuiltinTransports>
            <builtin>
                <initialPeersList>
                    <!-- the robot's (plant's) host -->
                    <locator>
                        <udpv4>
                            <address>10.213.0.1</address>
                        </udpv4>
                    </locator>
                    <!-- the controller's host -->
                    <locator>
                        <udpv4>
                            <address>10.213.0.2</address>
                        </udpv4>
                    </locator>
                </initialPeersList>
            </builtin>
        </rtps>
    </participant>
</profiles>
