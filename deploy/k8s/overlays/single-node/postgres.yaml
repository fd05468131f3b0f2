# PostgreSQL for a single-node fleet (a managed or replicated database for anything larger:
# overlays/scale-out). The password is the Secret erz-db's (key: password), as the services'.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: erz-postgres
spec:
  serviceName: erz-postgres
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: erz-postgres
  template:
    metadata:
      labels:
        app.kubernetes.io/name: erz-postgres
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: postgres
          image: postgres:15-bookworm
          env:
            - name: POSTGRES_USER
              value: erz
            - name: POSTGRES_DB
              value: erz
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: erz-db
                  key: password
            - name: PGDATA
              value: /var/lib/postgresql/data/pgdata
          ports:
            - {name: postgres, containerPort: 5432}
          livenessProbe:
            exec:
              command: ["pg_isready", "-U", "erz", "-d", "erz", "-h", "127.0.0.1"]
            initialDelaySeconds: 20
            periodSeconds: 10
          readinessProbe:
            exec:
              command: ["pg_isready", "-U", "erz", "-d", "erz", "-h", "127.0.0.1"]
            periodSeconds: 5
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {cpu: "2", memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - {name: data, mountPath: /var/lib/postgresql/data}
            - {name: run, mountPath: /var/run/postgresql}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: run
          emptyDir: {}
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
---
apiVersion: v1
kind: Service
metadata:
  name: erz-postgres
spec:
  selector:
    app.kubernetes.io/name: erz-postgres
  ports:
    - {name: postgres, port: 5432, targetPort: postgres}
