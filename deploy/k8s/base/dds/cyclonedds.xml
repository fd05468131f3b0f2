<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS 0.10 profile of the fleet's pods (ingest, registry, fleetd; the workers use no
     DDS). Like deploy/dds/lan.xml (see it for MaxMessageSize, FragmentSize, the buffers and
     WhcHigh), but with no multicast at all: pod networks rarely carry it, so participants find
     each other through unicast peers, the headless Services of dds-services.yaml, and the robots
     (outside the cluster) through the addresses an overlay adds. The discovery Tag comes from
     ERZ_DDS_TAG (erz-config): Cyclone expands ${...} in its configuration. -->
<CycloneDDS>
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface autodetermine="true"/></Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <MaxMessageSize>1472B</MaxMessageSize>
      <FragmentSize>1344B</FragmentSize>
    </General>
    <Discovery>
      <Tag>${ERZ_DDS_TAG}</Tag>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>20</MaxAutoParticipantIndex>
      <Peers>
        <Peer Address="erz-dds-ingest"/>
        <Peer Address="erz-dds-registry"/>
        <Peer Address="erz-dds-fleetd"/>
      </Peers>
    </Discovery>
    <Internal>
      <SocketReceiveBufferSize max="8MiB"/>
      <SocketSendBufferSize max="2MiB"/>
      <Watermarks><WhcHigh>4MiB</WhcHigh></Watermarks>
    </Internal>
  </Domain>
</CycloneDDS>
