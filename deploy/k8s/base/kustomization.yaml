# The ERZ fleet on Kubernetes, the parts every cluster has: ingest, the workers, the registry and
# fleetd, on an external PostgreSQL (erz-config's ERZ_STORE_URI) and one shared blob volume
# (erz-blobs, ReadWriteMany). Deploy an overlay, not this: overlays/single-node (PostgreSQL in the
# cluster, robots on the node's LAN) or overlays/scale-out (autoscaled workers). deploy/README.md.
#
# Secrets are referenced, never committed: erz-db (password), erz-registry-token (token) and
# erz-fleetd-tls (tls.crt, tls.key) must exist in the namespace before the pods start
# (deploy/README.md, "Secrets", makes them).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: erz
labels:
  - pairs:
      app.kubernetes.io/part-of: erz
resources:
  - namespace.yaml
  - blobs-pvc.yaml
  - dds-services.yaml
  - ingest.yaml
  - worker.yaml
  - registry.yaml
  - fleetd.yaml
configMapGenerator:
  # Settings every service reads (the store URI without its password, the DDS Tag, ports).
  - name: erz-config
    envs:
      - config.env
  # The Cyclone DDS profile of the pods (mounted at /etc/erz/dds, CYCLONEDDS_URI points at it).
  - name: erz-dds
    files:
      - dds.xml=dds/cyclonedds.xml
