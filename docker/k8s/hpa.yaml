# Scale on in-flight detect requests per pod (e3grasp_inflight_requests: queued + computing), served to
# the HPA as a Pods metric by prometheus-adapter (rule in docker/README.md). A pod with
# max_batch_size 4 keeps its latency near one batch time up to ~4 in flight; above that requests queue.
# CPU is a fallback signal that works without the adapter (the inference thread saturates its cores).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: e3grasp
  labels:
    app.kubernetes.io/name: e3grasp
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: e3grasp
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric:
          name: e3grasp_inflight_requests
        target:
          type: AverageValue
          averageValue: "3"
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 75
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      # Warm-up takes tens of seconds: do not flap replicas away on a short lull.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
