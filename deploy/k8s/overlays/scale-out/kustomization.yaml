# Many nodes: an external PostgreSQL (managed, replicated; its host below), the blob volume on
# ReadWriteMany storage (the cluster's default class, or name one in a patch), and the workers
# scaled by the job queue's depth (worker-hpa.yaml). Robots reach the cluster's DDS participants
# through the addresses in dds peers (deploy/README.md, "Kubernetes").
#   kubectl apply -k deploy/k8s/overlays/scale-out
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - worker-hpa.yaml
configMapGenerator:
  - name: erz-config
    behavior: merge
    literals:
      - ERZ_STORE_URI=postgresql://erz@erz-db.example.internal:5432/erz?sslmode=verify-full
patches:
  # The autoscaler owns the replica count from now on.
  - target:
      kind: Deployment
      name: erz-worker
    patch: |-
      - op: remove
        path: /spec/replicas
