# The gRPC servers: stateless pods (worlds and command leases live in the shared store), ready
# when grpc.health.v1 says SERVING. SIGTERM sets NOT_SERVING (the pod leaves the Service), lets
# sessions drain for [timeouts] drain (5 s), then ends what is left with UNAVAILABLE.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: elbowroom
  labels: {app.kubernetes.io/name: elbowroom}
spec:
  replicas: 3
  selector:
    matchLabels: {app.kubernetes.io/name: elbowroom}
  strategy:
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app.kubernetes.io/name: elbowroom}
    spec:
      terminationGracePeriodSeconds: 15
      containers:
        - name: elbowroom
          image: elbowroom:latest   # built from deploy/Containerfile
          args: ["serve", "--config", "/etc/elbowroom/serve.toml", "--store", "$(STORE_URL)"]
          env:
            - name: STORE_URL
              valueFrom: {secretKeyRef: {name: elbowroom-secrets, key: store-url}}
            - name: RUST_LOG
              value: info
          ports:
            - {name: grpc, containerPort: 50051}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 5
            periodSeconds: 10
          # Sized from the benches (README "A fleet of servers", sizing): 16 streams at 1 kHz per core with p99
          # under 1 ms, 64 sessions per pod; memory for the worlds held (estimated by
          # max_world_bytes) plus the process.
          resources:
            requests: {cpu: "4", memory: 512Mi}
            limits: {cpu: "4", memory: 1Gi}
          volumeMounts:
            - {name: config, mountPath: /etc/elbowroom/serve.toml, subPath: serve.toml}
            - {name: config, mountPath: /etc/elbowroom/robots.toml, subPath: robots.toml}
            - {name: tokens, mountPath: /etc/elbowroom/tokens, readOnly: true}
          securityContext:
            runAsNonRoot: true
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
      volumes:
        - name: config
          configMap: {name: elbowroom-config}
        - name: tokens
          secret:
            secretName: elbowroom-secrets
            items:
              - {key: fleet-planner, path: fleet-planner}
              - {key: operator, path: operator}
