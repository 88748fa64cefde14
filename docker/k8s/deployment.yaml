# e3grasp Deployment: CPU replicas behind docker/k8s/service.yaml, scaled by hpa.yaml.
# Probes use Kubernetes' native gRPC probe (GA since 1.27) against the standard grpc.health.v1 service:
# "" = liveness (never touches the model), "e3grasp.v1.GraspDetection" = readiness (weights loaded,
# warm-up done, not draining). On SIGTERM the pod goes NOT_SERVING, finishes in-flight work within
# E3GRASP_DRAIN_TIMEOUT_S (30 s) and exits 0; terminationGracePeriodSeconds (45) covers preStop (5) +
# drain (30) + margin, so Kubernetes never SIGKILLs a draining pod.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: e3grasp
  labels:
    app.kubernetes.io/name: e3grasp
    app.kubernetes.io/component: grasp-detection
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: e3grasp
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: e3grasp
        app.kubernetes.io/component: grasp-detection
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 45
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: e3grasp
      containers:
        - name: e3grasp
          image: e3grasp:cpu
          imagePullPolicy: IfNotPresent
          args: ["--max-batch-size", "4", "--max-delay-ms", "5", "--max-queue-size", "32"]
          env:
            - name: E3GRASP_NUM_THREADS
              value: "2"
            - name: OMP_NUM_THREADS
              value: "2"
            - name: E3GRASP_DRAIN_TIMEOUT_S
              value: "30"
            - name: E3GRASP_LOG_LEVEL
              value: info
            - name: E3GRASP_API_KEY
              valueFrom:
                secretKeyRef:
                  name: e3grasp-api-key
                  key: api-key
                  optional: true
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          startupProbe:
            grpc:
              port: 50051
              service: e3grasp.v1.GraspDetection
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 36
          readinessProbe:
            grpc:
              port: 50051
              service: e3grasp.v1.GraspDetection
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
            successThreshold: 1
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            preStop:
              exec:
                # Let endpoint removal reach every kube-proxy / load balancer before the drain starts.
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
