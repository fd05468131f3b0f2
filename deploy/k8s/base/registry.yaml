# The model registry: model versions and their signed manifests in its own volume (models/,
# uploads/, its signing key in keys/), aliases and their log in the PostgreSQL store's database
# (--store); announces alias changes on DDS. One replica on a ReadWriteOnce volume, Recreate.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: erz-registry-data
spec:
  accessModes:
    - ReadWriteOnce
  resources:
    requests:
      storage: 20Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: erz-registry
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: erz-registry
  template:
    metadata:
      labels:
        app.kubernetes.io/name: erz-registry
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
        - name: registry
          image: erz/fleet:latest
          command: ["/opt/erz/bin/registry"]
          args:
            - --data=/data
            - --store=$(ERZ_STORE_URI)
            - --address=0.0.0.0
            - --port=8600
            - --token-file=/run/secrets/erz/registry-token/token
            - --public-url=http://erz-registry.erz.svc:8600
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
            - {name: http, containerPort: 8600}
            - {name: dds-disc, containerPort: 7410, protocol: UDP}
            - {name: dds-data, containerPort: 7411, protocol: UDP}
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          resources:
            requests: {cpu: 100m, memory: 128Mi}
            limits: {cpu: "1", memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: token, mountPath: /run/secrets/erz/registry-token, readOnly: true}
            - {name: dds, mountPath: /etc/erz/dds, readOnly: true}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: erz-registry-data
        - name: token
          secret:
            secretName: erz-registry-token
            defaultMode: 0440
        - name: dds
          configMap:
            name: erz-dds
        - name: tmp
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: erz-registry
spec:
  selector:
    app.kubernetes.io/name: erz-registry
  ports:
    - {name: http, port: 8600, targetPort: http}
