#!/usr/bin/env python3
"""Prints the medians of the last `cargo bench` run and the peer ratios, from criterion's JSON.

Usage: python3 benches/summary.py [GROUP ...]   (default: every group under target/criterion)
"""
import json
import os
import sys

ROOT = os.path.join(os.path.dirname(__file__), "..", "target", "criterion")
RATIOS = [
    ("kinematics/k_fk", "kinematics/fk"),
    ("kinematics/k_ik_warm", "kinematics/ik_one_branch"),
    ("kinematics/k_ik_warm", "kinematics/ik_all_eight"),
]


def fmt(ns):
    if ns >= 1e6:
        return f"{ns / 1e6:.2f} ms"
    if ns >= 1e3:
        return f"{ns / 1e3:.2f} µs"
    return f"{ns:.0f} ns"


def medians(groups):
    out = {}
    for g in groups:
        gdir = os.path.join(ROOT, g)
        for b in sorted(os.listdir(gdir)):
            est = os.path.join(gdir, b, "new", "estimates.json")
            if os.path.exists(est):
                with open(est) as f:
                    e = json.load(f)["median"]
                out[f"{g}/{b}"] = (e["point_estimate"], e["confidence_interval"])
    return out


def main():
    groups = sys.argv[1:] or sorted(
        d for d in os.listdir(ROOT) if os.path.isdir(os.path.join(ROOT, d)) and d != "report"
    )
    m = medians(groups)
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
