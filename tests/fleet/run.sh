#!/usr/bin/env bash
# The fleet on loopback: one private redis-server, three `elbowroom serve --store redis://…`
# and HAProxy in front (deploy/haproxy/haproxy.cfg), then the checks of tests/fleet/fleet.py.
# Installs redis-server and haproxy (Debian packages) when missing, without starting their
# system services. Bounded: everything is killed on exit, the checks get 120 s.
#
#   tests/fleet/run.sh [BIN] [PYTHON]   (defaults: target/release/elbowroom, .venv/bin/python
#                                        with the client package installed)
#   tests/fleet/run.sh --install        (only install what is missing)
set -euo pipefail
cd "$(dirname "$0")/../.."
missing=()
command -v redis-server >/dev/null || missing+=(redis-server)
command -v haproxy >/dev/null || missing+=(haproxy)
if [ ${#missing[@]} -gt 0 ]; then
    echo "installing ${missing[*]}"
    # Keep the packages' services from starting: the test starts its own instances.
    POLICY=/usr/sbin/policy-rc.d
    [ -e "$POLICY" ] || { printf '#!/bin/sh\nexit 101\n' >"$POLICY"; chmod +x "$POLICY"; trap 'rm -f "$POLICY"' EXIT; }
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    rm -f "$POLICY"; trap - EXIT
fi
[ "${1:-}" = --install ] && exit 0
BIN="${1:-${CARGO_TARGET_DIR:-target}/release/elbowroom}"
PY="${2:-.venv/bin/python}"
RUN="$(mktemp -d)"
PIDS=()
cleanup() {
    for p in "${PIDS[@]}"; do kill -9 "$p" 2>/dev/null || true; done
    for p in "${PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
    rm -rf "$RUN"
}
trap cleanup EXIT
free_port() { "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
wait_line() { # file, pattern, what
    for _ in $(seq 200); do grep -q "$2" "$1" 2>/dev/null && return 0; sleep 0.05; done
    echo "$3 did not start:"; cat "$1" "${1%.out}.log" 2>/dev/null || true; exit 1
}

REDIS_PORT="$(free_port)"
mkdir -p "$RUN/redis"
redis-server --port "$REDIS_PORT" --bind 127.0.0.1 --save "" --appendonly yes --appendfsync always \
    --dir "$RUN/redis" >"$RUN/redis.out" 2>&1 &
PIDS+=($!)
wait_line "$RUN/redis.out" "Ready to accept connections" redis-server
URL="redis://127.0.0.1:$REDIS_PORT/0"

# Two exclusive robots (each one physical arm: one commander at a time, fleet-wide).
cat >"$RUN/robots.toml" <<'TOML'
[[robot]]
name = "arm-a"
preset = "iiwa14"

[[robot]]
name = "arm-b"
preset = "iiwa14"
TOML
cat >"$RUN/serve.toml" <<'TOML'
robots = "robots.toml"
[store]
lease_ttl = 1.0
TOML
ADDRS=(); SPIDS=(); LOGS=()
for i in 1 2 3; do
    "$BIN" serve --addr 127.0.0.1:0 --config "$RUN/serve.toml" --store "$URL" \
        >"$RUN/s$i.out" 2>"$RUN/s$i.log" &
    PIDS+=($!); SPIDS+=($!); LOGS+=("$RUN/s$i.log")
    wait_line "$RUN/s$i.out" '^listening on ' "server $i"
    ADDRS+=("$(sed -n 's/^listening on //p' "$RUN/s$i.out")")
done
FRONT="127.0.0.1:$(free_port)"
FLEET_FRONT="$FRONT" FLEET_S1="${ADDRS[0]}" FLEET_S2="${ADDRS[1]}" FLEET_S3="${ADDRS[2]}" \
    haproxy -db -f deploy/haproxy/haproxy.cfg >"$RUN/haproxy.out" 2>&1 &
PIDS+=($!)
for _ in $(seq 100); do "$PY" -c "import socket; socket.create_connection(('${FRONT%:*}', ${FRONT##*:}), 0.2)" 2>/dev/null && break; sleep 0.05; done
echo "fleet: redis $URL, servers ${ADDRS[*]}, proxy $FRONT"
set +e
timeout 120 "$PY" tests/fleet/fleet.py --front "$FRONT" \
    --servers "$(IFS=,; echo "${ADDRS[*]}")" --pids "$(IFS=,; echo "${SPIDS[*]}")" \
    --logs "$(IFS=,; echo "${LOGS[*]}")"
rc=$?
set -e
if [ $rc -ne 0 ]; then
    for f in "$RUN"/s*.log "$RUN/haproxy.out"; do echo "== $f (tail)"; tail -n 30 "$f"; done
fi
exit $rc
