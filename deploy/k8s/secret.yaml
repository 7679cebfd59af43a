# Bearer tokens (one file each, read through token_file) and the shared store's URL. Replace the
# placeholder values before applying, or create the Secret with kubectl create secret generic.
apiVersion: v1
kind: Secret
metadata:
  name: elbowroom-secrets
  labels: {app.kubernetes.io/name: elbowroom}
type: Opaque
stringData:
  store-url: "redis://:CHANGE-ME@elbowroom-redis:6379/0"
  redis-password: "CHANGE-ME"      # the trial Redis's (deploy/k8s/redis.yaml); in store-url too
  fleet-planner: "CHANGE-ME-planner-token"
  operator: "CHANGE-ME-operator-token"
