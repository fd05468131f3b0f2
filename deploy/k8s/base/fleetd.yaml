# fleetd: the control plane API and the web dashboard, over HTTPS (the certificate and key from
# the Secret erz-fleetd-tls, as cert-manager or `kubectl create secret tls` makes it), on the
# PostgreSQL store and the blob volume; talks to the robots over DDS and to the registry over
# HTTP with the registry's token. One replica: teleop sessions and WebSocket subscriptions live
# in its memory.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: erz-fleetd
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: erz-fleetd
  template:
    metadata:
      labels:
        app.kubernetes.io/name: erz-fleetd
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
        - name: fleetd
          image: erz/fleet:latest
          command: ["/opt/erz/bin/fleetd"]
          args:
            # Its own files beside the store (worker: the jobs' scratch and model files; fleetd:
            # models/ and eval/): a pod-local folder, the store itself is PostgreSQL's.
            - --data=/var/lib/erz
            - --store=$(ERZ_STORE_URI)
            - --blobs=$(ERZ_BLOBS_DIR)
            - --address=0.0.0.0
            - --port=8700
            - --registry=http://erz-registry:8600
            - --registry-token-file=/run/secrets/erz/registry-token/token
            - --tls-cert=/run/secrets/erz/tls/tls.crt
            - --tls-key=/run/secrets/erz/tls/tls.key
            - --web=/opt/erz/web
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
            - {name: https, containerPort: 8700}
            - {name: dds-disc, containerPort: 7410, protocol: UDP}
            - {name: dds-data, containerPort: 7411, protocol: UDP}
          livenessProbe:
            httpGet: {path: /healthz, port: https, scheme: HTTPS}
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: {path: /readyz, port: https, scheme: HTTPS}
            periodSeconds: 5
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {cpu: "2", memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - {name: blobs, mountPath: /blobs}
            - {name: token, mountPath: /run/secrets/erz/registry-token, readOnly: true}
            - {name: tls, mountPath: /run/secrets/erz/tls, readOnly: true}
            - {name: dds, mountPath: /etc/erz/dds, readOnly: true}
            - {name: tmp, mountPath: /tmp}
            - {name: data, mountPath: /var/lib/erz}
      volumes:
        - name: blobs
          persistentVolumeClaim:
            claimName: erz-blobs
        - name: token
          secret:
            secretName: erz-registry-token
            defaultMode: 0440
        - name: tls
          secret:
            secretName: erz-fleetd-tls
            defaultMode: 0440
        - name: dds
          configMap:
            name: erz-dds
        - name: tmp
          emptyDir: {}
        - name: data
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: erz-fleetd
spec:
  selector:
    app.kubernetes.io/name: erz-fleetd
  ports:
    - {name: https, port: 443, targetPort: https}
