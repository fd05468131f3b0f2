# The workers: each pod a pool over the store's job queue (filter, smooth, labels; training in
# a libtorch image). Stateless: any number run at once, the store's leases share the jobs out;
# overlays/scale-out scales them on the queue's depth (erz_jobs_queued). SIGTERM lets running
# jobs finish for --grace-s, then releases them, so the grace period below is longer.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: erz-worker
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: erz-worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: erz-worker
    spec:
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: erz/fleet:latest
          command: ["/opt/erz/bin/worker"]
          args:
            # Its own files beside the store (worker: the jobs' scratch and model files; fleetd:
            # models/ and eval/): a pod-local folder, the store itself is PostgreSQL's.
            - --data=/var/lib/erz
            - --store=$(ERZ_STORE_URI)
            - --blobs=$(ERZ_BLOBS_DIR)
            - --name=$(POD_NAME)
            - --concurrency=2
            - --grace-s=30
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
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - {name: metrics, containerPort: 9100}
          livenessProbe:
            httpGet: {path: /healthz, port: metrics}
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: {path: /readyz, port: metrics}
            periodSeconds: 5
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 4Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - {name: blobs, mountPath: /blobs}
            - {name: tmp, mountPath: /tmp}
            - {name: data, mountPath: /var/lib/erz}
      volumes:
        - name: blobs
          persistentVolumeClaim:
            claimName: erz-blobs
        - name: tmp
          emptyDir: {}
        - name: data
          emptyDir: {}
