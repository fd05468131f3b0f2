apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: erz-blobs
spec:
  accessModes:
    - ReadWriteOnce
  resources:
    requests:
      storage: 50Gi
