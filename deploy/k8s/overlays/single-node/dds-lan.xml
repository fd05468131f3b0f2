<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS 0.10 profile of the single-node cluster's pods, which run on the node's network
     (host-network.yaml): deploy/dds/lan.xml (see it for why each setting), plus the Tag from
     ERZ_DDS_TAG (erz-config), which Cyclone expands. Robots behind routers that drop multicast
     go in <Peers>, e.g. <Peer Address="10.0.0.21"/>. -->
<CycloneDDS>
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface autodetermine="true"/></Interfaces>
      <AllowMulticast>spdp</AllowMulticast>
      <MaxMessageSize>1472B</MaxMessageSize>
      <FragmentSize>1344B</FragmentSize>
    </General>
    <Discovery>
      <Tag>${ERZ_DDS_TAG}</Tag>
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
