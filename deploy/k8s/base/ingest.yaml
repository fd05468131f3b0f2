# ingest: episode chunks from the robots (DDS) into the PostgreSQL store and the blob volume.
# One replica: every ingest would take every chunk (DDS delivers to all readers), so a second
# one only writes duplicates; Recreate, so two never overlap during a rollout.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: erz-ingest
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: erz-ingest
  template:
    metadata:
      labels:
        app.kubernetes.io/name: erz-ingest
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: ingest
          image: erz/fleet:latest
          command: ["/opt/erz/bin/ingest"]
          args:
            - --store=$(ERZ_STORE_URI)
            - --blobs=$(ERZ_BLOBS_DIR)
            - --metrics-port=9100
            - --log-level=$(ERZ_LOG_LEVEL)
          envFrom:
            - configMapRef:
                name: erz-config
          env:
            - name: PGPASSWORD
              valueFrom:
                secretKeyRef:
                  name: erz-db
                  key: password
            - name: CYCLONEDDS_URI
              value: file:///etc/erz/dds/dds.xml
          ports:
            - {name: metrics, containerPort: 9100}
            - {name: dds-disc, containerPort: 7410, protocol: UDP}
            - {name: dds-data, containerPort: 7411, protocol: UDP}
          livenessProbe:
            httpGet: {path: /healthz, port: metrics}
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: {path: /readyz, port: metrics}
            periodSeconds: 5
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {cpu: "1", memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - {name: blobs, mountPath: /blobs}
            - {name: dds, mountPath: /etc/erz/dds, readOnly: true}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: blobs
          persistentVolumeClaim:
            claimName: erz-blobs
        - name: dds
          configMap:
            name: erz-dds
        - name: tmp
          emptyDir: {}
