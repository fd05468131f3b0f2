<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS 0.10 configuration for one machine: tests, the demo and the single-host default.
     Loopback only, no multicast: participants find each other by unicast discovery on lo.
     Use it as CYCLONEDDS_URI=file:///path/to/loopback.xml, or through erz::dds::CycloneUri, which
     appends a <Discovery><Tag> fragment (ERZ_DDS_TAG) so parallel test runs ignore each other.
     Why the numbers:
     - MaxAutoParticipantIndex: every process takes one participant index (= one port pair), and
       unicast discovery probes each index up to this one. Parallel test runs share the indices
       of the domain (the Tag does not), so leave ample room; 119 is the most domain 0 can have
       before its ports reach domain 1's.
     - MaxMessageSize/FragmentSize: lo has a 64 KiB MTU, so large datagrams cut the number of
       packets (and the per-packet work) for 1 MiB episode chunks by about ten times.
     - WhcHigh: the writer history cache's high-water mark; Cyclone's 500 kB default makes a
       reliable writer stall after every 1 MiB chunk until it is acknowledged.
     - SocketReceiveBufferSize: room for a few chunks in flight (the kernel may cap it at
       net.core.rmem_max, which Cyclone tolerates when no min is set). -->
<CycloneDDS>
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface name="lo"/></Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <MaxMessageSize>65000B</MaxMessageSize>
      <FragmentSize>60000B</FragmentSize>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>100</MaxAutoParticipantIndex>
      <Peers><Peer Address="127.0.0.1"/></Peers>
    </Discovery>
    <Internal>
      <SocketReceiveBufferSize max="8MiB"/>
      <Watermarks><WhcHigh>8MiB</WhcHigh></Watermarks>
    </Internal>
  </Domain>
</CycloneDDS>
