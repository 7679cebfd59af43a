#!/usr/bin/env python3
"""The README's gRPC tables, from one command: starts a release server on a free port and runs
`elbowroom bench-client` against it for every row, then prints the rows as Markdown.

Usage: python3 benches/grpc.py [--bin PATH] [--quick] [--background] [--viewers]

  --bin PATH     the elbowroom binary (default: target/release/elbowroom; build it first with
                 `cargo build --release`)
  --quick        one second per row instead of the README's 4-5 s (a smoke run, not figures)
  --background   also the rows measured beside heavy work (`bench-client --background`), with a
                 server whose `[limits] max_hull_points = 100000`
  --viewers      also 16 × 1 kHz with and without three live-view pages polling at 30 Hz
                 (`bench-client --viewers 3`), alternated three times each on servers started
                 with `--web-addr`, so that both sides see the same machine

Every row runs on its own fresh server, so one row's sessions or worlds cannot slow the next.
Each row also gives the server's CPU time (user + system, from /proc) per reply, which says how
many commands per second one core carries. The load average before each row is printed with it: on a shared machine it says how far the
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
# Alternated so that a change in the machine's load hits both sides alike; `{web}` is the
# server's live-view address.
VIEWER_ROWS = [
    (f"{label}, run {k}", args)
    for k in (1, 2, 3)
    for label, args in [
        ("16 × 1 kHz, no viewer (5 s)", ["--streams", "16", "--seconds", "5"]),
        ("16 × 1 kHz, 3 viewers at 30 Hz (5 s)", ["--streams", "16", "--seconds", "5", "--viewers", "3", "--web-addr", "{web}"]),
    ]
]


class Server:
    """`elbowroom serve --addr 127.0.0.1:0 --ephemeral [--config CFG] [--web-addr 127.0.0.1:0]`,
    stopped with SIGTERM."""

    def __init__(self, binary, config=None, web=False):
        self.log = tempfile.TemporaryFile()
        args = [binary, "serve", "--addr", "127.0.0.1:0", "--ephemeral"]
        if config:
            args += ["--config", config]
        if web:
            args += ["--web-addr", "127.0.0.1:0"]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=self.log, text=True)
        line = self.proc.stdout.readline()
        if not line.startswith("listening on "):
            self.stop()
            self.log.seek(0)
            sys.exit("the server did not start:\n" + self.log.read().decode(errors="replace"))
        self.addr = line.split()[-1]
        self.web = None
        if web:
            line = self.proc.stdout.readline()
            m = re.match(r"web view on http://([^/]+)/", line)
            if not m:
                self.stop()
                sys.exit(f"the server printed no web view address: {line!r}")
            self.web = m.group(1)

    def cpu_seconds(self):
        """The server's user + system CPU time so far (Linux /proc), seconds."""
        with open(f"/proc/{self.proc.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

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
    v = re.search(r"viewers \d+: (\d+) polls \(([0-9.]+)/s each\), (\d+) failed", text)
    if v:
        m["viewer_rate"], m["viewer_failed"] = float(v.group(2)), int(v.group(3))
    return m


def us(x):
    return f"{x / 1000:.2f} ms" if x >= 1000 else f"{x:.0f} µs"


def load():
    return f"{os.getloadavg()[0]:.1f}"


def run_rows(binary, rows, quick, config=None, unary=False, web=False):
    for label, args in rows:
        srv = Server(binary, config, web)
        if web:
            args = [a.replace("{web}", srv.web) for a in args]
        try:
            before = load()
            cpu0 = srv.cpu_seconds()
            m = parse(bench(binary, srv.addr, args, quick))
            m["cpu_us"] = (srv.cpu_seconds() - cpu0) / max(m["received"], 1) * 1e6
        finally:
            srv.stop()
        if "--viewers" in args:
            # A row "with viewers" whose viewers did not poll would measure nothing.
            if "viewer_rate" not in m or m["viewer_failed"] or m["viewer_rate"] < 1:
                sys.exit(f"{label}: the viewers did not poll as they should: {m}")
            label = f"{label}, {m['viewer_rate']:.1f} polls/s each"
        if unary:
            print(
                f"| {label} | {m['throughput']:.0f} calls/s | {us(m['p50'])} | {us(m['p99'])} "
                f"| {us(m['p999'])} | {m['cpu_us']:.1f} µs | {before} |"
            )
        else:
            lost = "" if not m["errors"] else ", stream errors"
            print(
                f"| {label} | {int(m['received'])} / {int(m['sent'])}, "
                f"{int(m['out_of_order'])} out of order{lost} | {us(m['p50'])} | {us(m['p99'])} "
                f"| {us(m['p999'])} | {m['throughput']:.0f}/s | {m['cpu_us']:.1f} µs | {before} |"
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
    print("\n| streams × rate | replies | p50 | p99 | p99.9 | throughput | server CPU per reply | load before |")
    print("|---|---|---|---|---|---|---|---|")
    run_rows(binary, STREAM_ROWS, quick)
    print("\n| unary `Resolve` | calls/s | p50 | p99 | p99.9 | server CPU per call | load before |")
    print("|---|---|---|---|---|---|---|")
    run_rows(binary, UNARY_ROWS, quick, unary=True)
    if "--background" in args:
        with tempfile.TemporaryDirectory() as d:
            cfg = os.path.join(d, "serve.toml")
            with open(cfg, "w") as f:
                f.write("[limits]\nmax_hull_points = 100000\n")
            print("\n| 16 × 1 kHz beside heavy work | replies | p50 | p99 | p99.9 | throughput | server CPU per reply | load before |")
            print("|---|---|---|---|---|---|---|---|")
            run_rows(binary, BACKGROUND_ROWS, quick, config=cfg)
    if "--viewers" in args:
        print("\n| 16 × 1 kHz and the live view | replies | p50 | p99 | p99.9 | throughput | server CPU per reply | load before |")
        print("|---|---|---|---|---|---|---|---|")
        run_rows(binary, VIEWER_ROWS, quick, web=True)


if __name__ == "__main__":
    main()
