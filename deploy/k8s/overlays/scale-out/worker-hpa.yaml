# Workers scaled by the queue's depth: erz_jobs_queued (jobs waiting in the store's queue, from
# the services' /metrics) through the cluster's external metrics API, which a metrics adapter
# serves (e.g. prometheus-adapter with the rule in deploy/README.md). About 8 queued jobs per
# worker pod (each runs --concurrency=2); scale-down waits 5 minutes so that a burst of episodes
# does not start and stop pods over and over.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: erz-worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: erz-worker
  minReplicas: 1
  maxReplicas: 16
  metrics:
    - type: External
      external:
        metric:
          name: erz_jobs_queued
        target:
          type: AverageValue
          averageValue: "8"
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
    scaleUp:
      stabilizationWindowSeconds: 30
