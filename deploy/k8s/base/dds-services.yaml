# Headless Services that give each DDS participant of the cluster a stable DNS name, which the
# pods' Cyclone profile (dds/cyclonedds.xml) lists as unicast discovery peers: pod networks
# rarely carry multicast. The ports are Cyclone's for domain 0 (7400 + 2 x participant index,
# discovery and data), for the first participant indices.
apiVersion: v1
kind: Service
metadata:
  name: erz-dds-ingest
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: erz-ingest
  ports:
    - {name: dds-disc, port: 7410, protocol: UDP}
    - {name: dds-data, port: 7411, protocol: UDP}
---
apiVersion: v1
kind: Service
metadata:
  name: erz-dds-registry
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: erz-registry
  ports:
    - {name: dds-disc, port: 7410, protocol: UDP}
    - {name: dds-data, port: 7411, protocol: UDP}
---
apiVersion: v1
kind: Service
metadata:
  name: erz-dds-fleetd
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: erz-fleetd
  ports:
    - {name: dds-disc, port: 7410, protocol: UDP}
    - {name: dds-data, port: 7411, protocol: UDP}
