<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS 0.10 configuration for a fleet spread over a LAN (robots, ingest, fleet,
     registry on different hosts of one subnet). Point CYCLONEDDS_URI at it (file://...); add a
     <Discovery><Tag> (erz::dds::CycloneUri does, from ERZ_DDS_TAG) to keep staging and
     production fleets on one network apart.
     Why the settings:
     - Interfaces: Cyclone picks the best non-loopback interface; name one explicitly
       (<NetworkInterface name="wlan0"/>) on hosts with several.
     - AllowMulticast spdp: participants find each other by multicast, but data goes unicast:
       on Wi-Fi, multicast is sent at the lowest rate and unacknowledged by the link layer, which
       is wrong for 1 MiB episode chunks and teleop. Hosts behind routers that drop multicast go
       in <Peers> (unicast discovery), e.g. <Peer Address="10.0.0.5"/>.
     - MaxMessageSize/FragmentSize: one fragment per Ethernet frame (1500 MTU minus IP/UDP/RTPS
       headers), so no IP fragmentation: losing one IP fragment loses the whole datagram, and a
       1 MiB chunk would then be retransmitted in 14 kB units instead of 1.3 kB ones.
     - SocketReceiveBufferSize: a 1 MiB chunk is about 800 datagrams arriving in a burst; 8 MiB
       holds several chunks (the kernel caps it at net.core.rmem_max; raise that on ingest hosts:
       sysctl -w net.core.rmem_max=8388608).
     - WhcHigh: let a reliable writer have a few MiB unacknowledged before it throttles; with
       Cyclone's 500 kB default every 1 MiB chunk waits for a round trip. -->
<CycloneDDS>
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface autodetermine="true"/></Interfaces>
      <AllowMulticast>spdp</AllowMulticast>
      <MaxMessageSize>1472B</MaxMessageSize>
      <FragmentSize>1344B</FragmentSize>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>100</MaxAutoParticipantIndex>
    </Discovery>
    <Internal>
      <SocketReceiveBufferSize max="8MiB"/>
      <SocketSendBufferSize max="2MiB"/>
      <Watermarks><WhcHigh>4MiB</WhcHigh></Watermarks>
    </Internal>
  </Domain>
</CycloneDDS>
