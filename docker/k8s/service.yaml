# ClusterIP Service for REST (8000) and gRPC (50051). Kube-proxy balances per TCP connection, and a gRPC
# channel is one long-lived HTTP/2 connection: use e3grasp-headless with a client-side round-robin
# policy (dns:///e3grasp-headless:50051) or an L7 mesh/ingress to spread gRPC calls across pods.
apiVersion: v1
kind: Service
metadata:
  name: e3grasp
  labels:
    app.kubernetes.io/name: e3grasp
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: e3grasp
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
---
apiVersion: v1
kind: Service
metadata:
  name: e3grasp-headless
  labels:
    app.kubernetes.io/name: e3grasp
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: e3grasp
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
