# The shared blob store (episode payloads, frames, tracks, model weights): ingest writes it, the
# workers and fleetd read and write it, from any node, so ReadWriteMany (NFS, CephFS, EFS, ...;
# the overlays or the cluster pick the storage class).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: erz-blobs
spec:
  accessModes:
    - ReadWriteMany
  resources:
    requests:
      storage: 200Gi
