#!/usr/bin/env bash
# The "portable x86-64 build" column of the README's kinematics table: the same kinematics bench
# built for the x86-64 baseline (SSE2 only, in its own target directory) beside the default
# x86-64-v3 build, run alternately twice so that both see the same machine load.
#
#     bash benches/portable.sh      # then read the two tables it prints
set -euo pipefail
cd "$(dirname "$0")/.."
ARGS=(--warm-up-time 1 --measurement-time 3)
for _ in 1 2; do
    cargo bench --bench kinematics -- "${ARGS[@]}"
    CARGO_TARGET_DIR=target/portable RUSTFLAGS="-C target-cpu=x86-64" \
        cargo bench --bench kinematics -- "${ARGS[@]}"
done
echo "default build (x86-64-v3):"
python3 benches/summary.py kinematics
echo "portable build (x86-64):"
python3 benches/summary.py --root target/portable/criterion kinematics
