#!/usr/bin/env bash
# How many command-lease renewals one Redis takes per second, with every write fsynced as the
# fleet set-up runs it: the renewal script itself (read from src/access/shared_lease.rs) on a
# held lease, by redis-benchmark (Debian's redis-tools, installed with redis-server):
#   bash benches/lease_renewals.sh [CLIENTS]      (default 20 concurrent clients, 50 000 calls)
set -euo pipefail
cd "$(dirname "$0")/.."
CLIENTS="${1:-20}"
SCRIPT="$(sed -n '/^const RENEW: &str = r"$/,/^";$/p' src/access/shared_lease.rs | sed '1d;$d')"
[ -n "$SCRIPT" ] || { echo "no RENEW script found in src/access/shared_lease.rs" >&2; exit 1; }
DIR="$(mktemp -d)"
PORT="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
redis-server --port "$PORT" --bind 127.0.0.1 --save "" --appendonly yes --appendfsync always \
    --dir "$DIR" >/dev/null &
PID=$!
trap 'kill "$PID" 2>/dev/null || true; wait "$PID" 2>/dev/null || true; rm -rf "$DIR"' EXIT
for _ in $(seq 100); do redis-cli -p "$PORT" ping >/dev/null 2>&1 && break; sleep 0.05; done
redis-cli -p "$PORT" set lease:arm holder >/dev/null
# Each call extends the lease (a write, so an fsync) and finds no take-over request: checked once.
[ "$(redis-cli -p "$PORT" EVAL "$SCRIPT" 2 lease:arm takeover:arm holder 2000 | head -1)" = 1 ] ||
    { echo "the renewal script did not renew" >&2; exit 1; }
redis-benchmark -p "$PORT" -q -n 50000 -c "$CLIENTS" \
    EVAL "$SCRIPT" 2 lease:arm takeover:arm holder 2000 | tr '\r' '\n' | grep 'requests per second'
