# Voluntary disruptions (node drains, upgrades) keep at least one ready replica serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: e3grasp
  labels:
    app.kubernetes.io/name: e3grasp
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: e3grasp
