#!/usr/bin/env python3
"""Prints the medians of the last `cargo bench` run, and the peer ratios, from criterion's JSON.

Usage: python3 benches/summary.py [--root DIR] [PREFIX ...]

Every benchmark criterion stored under target/criterion is listed by its full id (as the bench
named it, e.g. `kinematics/fk`, `elbow_qp/certify_first`, `clearance_and_slope/16/influence_0.2`),
at whatever depth criterion keeps it; PREFIX arguments keep only ids that start with one of them.
`--root` reads another criterion directory (e.g. a build with its own CARGO_TARGET_DIR).
"""
import json
import os
import sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "target", "criterion")
RATIOS = [
    ("kinematics/k_fk", "kinematics/fk"),
    ("kinematics/k_ik_warm", "kinematics/ik_one_branch"),
    ("kinematics/k_ik_warm", "kinematics/ik_all_eight"),
    ("elbow_qp/in_place_update", "elbow_qp/certify_first"),
]


def fmt(ns):
    if ns >= 1e6:
        return f"{ns / 1e6:.2f} ms"
    if ns >= 1e3:
        return f"{ns / 1e3:.2f} µs"
    return f"{ns:.0f} ns"


def medians(root):
    """{full id: (median ns, confidence interval)} of every stored benchmark."""
    out = {}
    for d, _, files in os.walk(root):
        if os.path.basename(d) != "new" or "estimates.json" not in files:
            continue
        with open(os.path.join(d, "benchmark.json")) as f:
            full_id = json.load(f)["full_id"]
        with open(os.path.join(d, "estimates.json")) as f:
            e = json.load(f)["median"]
        out[full_id] = (e["point_estimate"], e["confidence_interval"])
    return dict(sorted(out.items()))


def main():
    args = sys.argv[1:]
    root = ROOT
    if args[:1] == ["--root"]:
        root, args = args[1], args[2:]
    if not os.path.isdir(root):
        sys.exit(f"{root}: no criterion results; run `cargo bench` first")
    m = {k: v for k, v in medians(root).items() if not args or k.startswith(tuple(args))}
    print("| bench | median | 95% CI |")
    print("|---|---|---|")
    for k, (v, ci) in m.items():
        print(f"| {k} | {fmt(v)} | {fmt(ci['lower_bound'])} – {fmt(ci['upper_bound'])} |")
    for a, b in RATIOS:
        if a in m and b in m:
            print(f"\n{a} / {b} = {m[a][0] / m[b][0]:.1f}×", end="")
    print()


if __name__ == "__main__":
    main()
