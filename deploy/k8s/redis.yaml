# A single Redis 7 for trying the fleet out: AOF with fsync on every write, so an acknowledged
# world change survives its restart. In production use the Redis your operators already run
# (replicated, with failover); point the Secret's store-url at it.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: elbowroom-redis
  labels: {app.kubernetes.io/name: elbowroom-redis}
spec:
  serviceName: elbowroom-redis
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: elbowroom-redis}
  template:
    metadata:
      labels: {app.kubernetes.io/name: elbowroom-redis}
    spec:
      containers:
        - name: redis
          image: redis:7
          args: ["--appendonly", "yes", "--appendfsync", "always", "--requirepass", "$(REDIS_PASSWORD)"]
          env:
            - name: REDIS_PASSWORD   # the same password as in the Secret's store-url
              valueFrom: {secretKeyRef: {name: elbowroom-secrets, key: redis-password}}
          ports:
            - {name: redis, containerPort: 6379}
          resources:
            requests: {cpu: 500m, memory: 256Mi}
            limits: {memory: 1Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
  volumeClaimTemplates:
    - metadata: {name: data}
      spec:
        accessModes: [ReadWriteOnce]
        resources: {requests: {storage: 1Gi}}
---
apiVersion: v1
kind: Service
metadata:
  name: elbowroom-redis
  labels: {app.kubernetes.io/name: elbowroom-redis}
spec:
  selector: {app.kubernetes.io/name: elbowroom-redis}
  ports:
    - {name: redis, port: 6379, targetPort: redis}
