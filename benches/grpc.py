#!/usr/bin/env python3
"""The README's gRPC tables, from one command: starts a release server on a free port and runs
`elbowroom bench-client` against it for every row, then prints the rows as Markdown.

Usage: python3 benches/grpc.py [--bin PATH] [--quick] [--background]

  --bin PATH     the elbowroom binary (default: target/release/elbowroom; build it first with
                 `cargo build --release`)
  --quick        one second per row instead of the README's 4-5 s (a smoke run, not figures)
  --background   also the rows measured beside heavy work (`bench-client --background`), with a
                 server whose `[limits] max_hull_points = 100000`

Every row runs on its own fresh server, so one row's sessions or worlds cannot slow the next.
The load average before each row is printed with it: on a shared machine it says how far the
figures are from an idle one.
"""
import os
import re
import subprocess
import sys
import tempfile
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")

STREAM_ROWS = [
    ("4 × 1 kHz (4 s)", ["--streams", "4", "--seconds", "4"]),
    ("16 × 1 kHz (5 s), run 1", ["--streams", "16", "--seconds", "5"]),
    ("16 × 1 kHz (5 s), run 2", ["--streams", "16", "--seconds", "5"]),
    ("16 × 1 kHz (5 s), run 3", ["--streams", "16", "--seconds", "5"]),
    ("16 × 1 kHz on one connection (`--connections 1`)", ["--streams", "16", "--seconds", "5", "--connections", "1"]),
    ("32 × 1 kHz (4 s)", ["--streams", "32", "--seconds", "4"]),
    ("64 × 1 kHz (4 s)", ["--streams", "64", "--seconds", "4"]),
]
UNARY_ROWS = [
    ("1 caller", ["--unary", "--streams", "1", "--seconds", "4"]),
    ("4 callers", ["--unary", "--streams", "4", "--seconds", "4"]),
    ("16 callers", ["--unary", "--streams", "16", "--seconds", "4"]),
]
BACKGROUND_ROWS = [
    ("16 × 1 kHz, no background (10 s)", ["--streams", "16", "--seconds", "10"]),
    ("16 × 1 kHz, `--background` (10 s)", ["--streams", "16", "--seconds", "10", "--background"]),
    ("PlanPaths only (`--background-hull-points 0`)", ["--streams", "16", "--seconds", "10", "--background", "--background-hull-points", "0"]),
    ("hull PutWorld only (`--background-paths 0`)", ["--streams", "16", "--seconds", "10", "--background", "--background-paths", "0"]),
]


class Server:
    """`elbowroom serve --addr 127.0.0.1:0 --ephemeral [--config CFG]`, stopped with SIGTERM."""

    def __init__(self, binary, config=None):
        self.log = tempfile.TemporaryFile()
        args = [binary, "serve", "--addr", "127.0.0.1:0", "--ephemeral"]
        if config:
            args += ["--config", config]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=self.log, text=True)
        line = self.proc.stdout.readline()
        if not line.startswith("listening on "):
            self.stop()
            self.log.seek(0)
            sys.exit("the server did not start:\n" + self.log.read().decode(errors="replace"))
        self.addr = line.split()[-1]

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def bench(binary, addr, args, quick):
    if quick:
        args = list(args)
        i = args.index("--seconds")
        args[i + 1] = "1"
    cmd = [binary, "bench-client", "--addr", addr, "--robot", "iiwa14", "--rate", "1000", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{out.stderr}")
    return out.stdout


def parse(text):
    """The numbers of `BenchReport::summary`."""
    num = r"([0-9.]+|NaN|nan|inf)"
    m = {}
    for key, pat in [
        ("sent", r"sent (\d+)"),
        ("received", r"received (\d+)"),
        ("missing", r"missing (\d+)"),
        ("out_of_order", r"out_of_order (\d+)"),
        ("p50", rf"p50 {num} us"),
        ("p99", rf"p99 {num} us"),
        ("p999", rf"p99\.9 {num} us"),
        ("throughput", rf"throughput {num} replies/s"),
    ]:
        found = re.search(pat, text)
        if not found:
            sys.exit(f"bench-client printed no {key}:\n{text}")
        m[key] = float(found.group(1))
    m["errors"] = "stream errors" in text
    return m


def us(x):
    return f"{x / 1000:.2f} ms" if x >= 1000 else f"{x:.0f} µs"


def load():
    return f"{os.getloadavg()[0]:.1f}"


def run_rows(binary, rows, quick, config=None, unary=False):
    for label, args in rows:
        srv = Server(binary, config)
        try:
            before = load()
            m = parse(bench(binary, srv.addr, args, quick))
        finally:
            srv.stop()
        if unary:
            print(
                f"| {label} | {m['throughput']:.0f} calls/s | {us(m['p50'])} | {us(m['p99'])} "
                f"| {us(m['p999'])} | {before} |"
            )
        else:
            lost = "" if not m["errors"] else ", stream errors"
            print(
                f"| {label} | {int(m['received'])} / {int(m['sent'])}, "
                f"{int(m['out_of_order'])} out of order{lost} | {us(m['p50'])} | {us(m['p99'])} "
                f"| {us(m['p999'])} | {m['throughput']:.0f}/s | {before} |"
            )
        time.sleep(1)


def main():
    args = sys.argv[1:]
    binary = os.path.join(ROOT, "target", "release", "elbowroom")
    if "--bin" in args:
        binary = args[args.index("--bin") + 1]
    quick = "--quick" in args
    if not os.access(binary, os.X_OK):
        sys.exit(f"{binary}: not found; run `cargo build --release` first")
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores")
    print("\n| streams × rate | replies | p50 | p99 | p99.9 | throughput | load before |")
    print("|---|---|---|---|---|---|---|")
    run_rows(binary, STREAM_ROWS, quick)
    print("\n| unary `Resolve` | calls/s | p50 | p99 | p99.9 | load before |")
    print("|---|---|---|---|---|---|")
    run_rows(binary, UNARY_ROWS, quick, unary=True)
    if "--background" in args:
        with tempfile.TemporaryDirectory() as d:
            cfg = os.path.join(d, "serve.toml")
            with open(cfg, "w") as f:
                f.write("[limits]\nmax_hull_points = 100000\n")
            print("\n| 16 × 1 kHz beside heavy work | replies | p50 | p99 | p99.9 | throughput | load before |")
            print("|---|---|---|---|---|---|---|")
            run_rows(binary, BACKGROUND_ROWS, quick, config=cfg)


if __name__ == "__main__":
    main()
