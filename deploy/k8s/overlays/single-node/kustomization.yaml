# One node (k3s, kind, a single VM): PostgreSQL in the cluster (postgres.yaml), the blob volume
# ReadWriteOnce (one node: every pod mounts it anyway; local-path storage has no ReadWriteMany),
# and ingest, the registry and fleetd on the node's own network, so that robots on the node's
# LAN find them by DDS as they find hosts running the systemd units (dds-lan.xml).
#   kubectl apply -k deploy/k8s/overlays/single-node
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - postgres.yaml
configMapGenerator:
  - name: erz-dds
    behavior: replace
    files:
      - dds.xml=dds-lan.xml
patches:
  - path: blobs-rwo.yaml
  - path: host-network.yaml
    target:
      kind: Deployment
      name: erz-(ingest|registry|fleetd)
