# One address for the fleet. Kubernetes balances TCP connections, not gRPC calls, so clients
# that keep one connection stay on one pod: put an HTTP/2-aware proxy in front (the HAProxy set-up
# in deploy/haproxy, routing a robot's streams by the `elbowroom-robot` header) or use a
# headless Service with client-side balancing. Either way the shared lease keeps one commander
# per robot.
apiVersion: v1
kind: Service
metadata:
  name: elbowroom
  labels: {app.kubernetes.io/name: elbowroom}
spec:
  selector: {app.kubernetes.io/name: elbowroom}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: kubernetes.io/h2c}
---
# The same pods, one DNS record each: for HAProxy's server-template or client-side balancing.
apiVersion: v1
kind: Service
metadata:
  name: elbowroom-pods
  labels: {app.kubernetes.io/name: elbowroom}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: elbowroom}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
