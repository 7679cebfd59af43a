# The servers' serve.toml (every pod the same). The shared store's URL comes from the Secret
# (it may carry a password) through --store; tokens come from the Secret's files.
apiVersion: v1
kind: ConfigMap
metadata:
  name: elbowroom-config
  labels: {app.kubernetes.io/name: elbowroom}
data:
  serve.toml: |
    addr = "0.0.0.0:50051"
    robots = "/etc/elbowroom/robots.toml"
    [limits]
    max_sessions = 64          # 16 streams per core at 1 kHz (README "A fleet of servers", sizing) × 4 cores
    [store]
    lease_ttl = 2.0            # a dead pod's robots are free again within 2 s
    [tokens.fleet-planner]
    token_file = "/etc/elbowroom/tokens/fleet-planner"
    robots = ["*"]
    permissions = ["use", "command", "edit_world"]
    [tokens.operator]
    token_file = "/etc/elbowroom/tokens/operator"
    robots = ["*"]
    permissions = ["use", "command", "take_over", "edit_world"]
  robots.toml: |
    # One entry per physical arm: exclusive, one commander at a time across the fleet.
    [[robot]]
    name = "cell-1-arm"
    preset = "iiwa14"
