#!/usr/bin/env bash
# Instructions per call of the kinematics hot paths, by callgrind (needs valgrind):
#   bash benches/instructions.sh [MODE ...]     (default: fk ik_one_branch ik_all_eight;
#   also live_publish live_read)
# Each mode runs at 0 and N calls; the difference over N is the per-call count, set-up excluded.
set -euo pipefail
cd "$(dirname "$0")/.."
N=20000
BIN="$(cargo bench --bench instructions --no-run --message-format=json 2>/dev/null |
    sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | tail -1)"
[ -x "$BIN" ] || { echo "could not build benches/instructions.rs" >&2; exit 1; }
OUT="$(mktemp -d)"
trap 'rm -rf "$OUT"' EXIT
count() {
    valgrind --tool=callgrind --callgrind-out-file="$OUT/cg" "$BIN" "$1" "$2" >/dev/null 2>"$OUT/err" ||
        { grep -v '^==' "$OUT/err" >&2; return 1; }
    sed -n 's/^summary: \([0-9]*\).*/\1/p' "$OUT/cg"
}
modes=("$@")
[ ${#modes[@]} -gt 0 ] || modes=(fk ik_one_branch ik_all_eight)
for m in "${modes[@]}"; do
    a="$(count "$m" 0)"
    b="$(count "$m" "$N")"
    [ -n "$a" ] && [ -n "$b" ] || { echo "$m: callgrind gave no count" >&2; exit 1; }
    echo "$m $(((b - a) / N)) instructions per call"
done
