"""The fleet checks, run by tests/fleet/run.sh against three servers that share one Redis store,
behind HAProxy (deploy/haproxy/haproxy.cfg), all on loopback.

1. A Teleop stream through the proxy at 1 kHz: every reply in order, continuous.
2. A world change made through one server is seen by a session on another (delay measured).
3. The server holding a stream is killed (SIGKILL) mid-stream: the stream ends UNAVAILABLE, the
   client reconnects through the proxy, re-seeds from its last solution's joints and goes on,
   continuous, on another server. World changes acknowledged meanwhile (through the proxy,
   round-robin) are all present on every surviving server.
4. Never two commanders: while a session commands a robot, a session for it on any other
   server is refused; a take-over from another server ends the holder with ABORTED first.

Prints one line per check and `N passed, 0 failed` at the end; exits non-zero on a failure.
"""

import argparse
import os
import re
import signal
import sys
import threading
import time

import grpc
import numpy as np

from elbowroom import Client, ElbowroomError, cuboid, Pose

Q0 = [0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]
PASSED = []


def check(name, ok, detail=""):
    print(f"{'PASS' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}", flush=True)
    if not ok:
        print(f"{len(PASSED)} passed, 1 failed")
        sys.exit(1)
    PASSED.append(name)


def circle(p0, k, rate=1000.0, radius=0.02, period=2.0):
    """The k-th target: p0 moved on a circle in the base y-z plane."""
    ph = 2 * np.pi * (k / rate) / period
    return p0.translated(dy=radius * np.sin(ph), dz=radius * (1 - np.cos(ph)))


class Stream:
    """A Teleop session driven at `rate` Hz by its own thread, replies read by another; keeps
    every reply, the stream's end (an ElbowroomError or None) and the last solution's joints."""

    def __init__(self, client, robot, p0, k0=0, seed=None, world="", rate=1000.0):
        self.session = client.teleop(robot, world=world, seed=seed, session_timeout=5.0)
        self.p0, self.k, self.rate = p0, k0, rate
        self.replies = []  # (time, reply)
        self.sent = {}
        self.error = None
        self.stop = threading.Event()
        self.ended = threading.Event()
        self.lock = threading.Lock()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.writer = threading.Thread(target=self._write, daemon=True)

    def start(self):
        # The first command answers (or refuses) the session before the pace starts.
        r = self.session.command(circle(self.p0, self.k), dt=1.0 / self.rate, timeout=10)
        self.replies.append((time.perf_counter(), r))
        self.k += 1
        self.reader.start()
        self.writer.start()
        return self

    def _write(self):
        t = time.perf_counter()
        while not self.stop.is_set() and not self.ended.is_set():
            t += 1.0 / self.rate
            d = t - time.perf_counter()
            if d > 0:
                time.sleep(d)
            try:
                seq = self.session.send(circle(self.p0, self.k), dt=1.0 / self.rate)
            except Exception:
                return
            self.sent[seq] = time.perf_counter()
            self.k += 1

    def _read(self):
        try:
            while True:
                r = self.session.recv(timeout=10)
                with self.lock:
                    self.replies.append((time.perf_counter(), r))
        except ElbowroomError as e:
            self.error = e
        except EOFError:
            pass
        except Exception as e:  # a timeout, for the report
            self.error = e
        self.ended.set()

    def last_q(self):
        with self.lock:
            for _, r in reversed(self.replies):
                if r.solution.q is not None:
                    return r.solution.q
        return None

    def close(self):
        self.stop.set()
        self.writer.join(timeout=5)
        self.session.close()
        self.reader.join(timeout=5)


def continuity(replies, bound=0.05):
    """The largest joint step between consecutive solutions, and whether each was commanded."""
    qs = [r.solution.q for _, r in replies if r.solution.q is not None]
    steps = [float(np.max(np.abs(b - a))) for a, b in zip(qs, qs[1:])]
    moved = all(r.solution.outcome in ("ok", "tracking") for _, r in replies)
    return (max(steps) if steps else 0.0), moved


def opened_on(logs, robot, before):
    """The server whose log gained a `session start` line for `robot` since the counts `before`."""
    now = starts(logs, robot)
    grew = [i for i, (a, b) in enumerate(zip(before, now)) if b > a]
    return grew[0] if len(grew) == 1 else None


def starts(logs, robot):
    """How many sessions of `robot` each server's log says it started."""
    ansi = re.compile(r"\x1b\[[0-9;]*m")
    out = []
    for path in logs:
        with open(path, errors="replace") as f:
            out.append(
                sum(
                    1
                    for line in f
                    if "session start" in line and f"robot={robot} " in ansi.sub("", line)
                )
            )
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--front", required=True)
    ap.add_argument("--servers", required=True, help="host:port,host:port,host:port")
    ap.add_argument("--pids", required=True)
    ap.add_argument("--logs", required=True)
    a = ap.parse_args()
    servers = a.servers.split(",")
    pids = [int(p) for p in a.pids.split(",")]
    logs = a.logs.split(",")
    front = Client(a.front, timeout=10)
    direct = [Client(s, timeout=10) for s in servers]
    for c in [front] + direct:
        c.wait_ready(timeout=10)
    p0 = front.fk("arm-a", Q0).pose

    # 1. 1 kHz through the proxy.
    before = starts(logs, "arm-a")
    s = Stream(front, "arm-a", p0, seed=Q0).start()
    time.sleep(0.2)
    host = opened_on(logs, "arm-a", before)
    time.sleep(2.0)
    with s.lock:
        n = len(s.replies)
        first, last = s.replies[0][0], s.replies[-1][0]
        lat = [t - s.sent[r.seq] for t, r in s.replies[1:] if r.seq in s.sent]
        seqs = [r.seq for _, r in s.replies]
    rate = (n - 1) / (last - first)
    step, moved = continuity(s.replies)
    check(
        "1 kHz stream through the proxy",
        s.error is None and rate > 900 and seqs == sorted(seqs) and moved and step < 0.05,
        f"{n} replies at {rate:.0f} Hz, in order, reply latency p50 {np.percentile(lat, 50)*1e3:.2f} ms "
        f"p99 {np.percentile(lat, 99)*1e3:.2f} ms, largest joint step {step:.4f} rad",
    )

    # 2. A world change through one server, seen by a session on another.
    others = [i for i in range(3) if i != host]
    writer_i, session_i = others[0], others[1]
    direct[writer_i].put_world("cell", obstacles=[cuboid("far", Pose((3.0, 3.0, 0.0)), (0.1, 0.1, 0.1))])
    pb = direct[session_i].fk("arm-b", Q0).pose
    t = Stream(direct[session_i], "arm-b", pb, seed=Q0, world="cell").start()
    delays = []
    for i in range(20):
        v = direct[writer_i].update_world("cell", add=[cuboid(f"far{i}", Pose((3.0, -3.0, 0.1 * i)), (0.05, 0.05, 0.05))]).version
        acked = time.perf_counter()
        while True:
            with t.lock:
                seen = [tt for tt, r in t.replies if r.solution.world_version >= v and tt >= acked]
            if seen or time.perf_counter() - acked > 2:
                break
            time.sleep(0.0005)
        delays.append((seen[0] - acked) if seen else float("inf"))
        time.sleep(0.02)
    t.close()
    check(
        "a world change through one server reaches a session on another",
        max(delays) < 0.5 and t.error is None,
        f"server {writer_i + 1} → a session on server {session_i + 1}: 20 changes, seen after "
        f"p50 {np.percentile(delays, 50)*1e3:.1f} ms, max {max(delays)*1e3:.1f} ms "
        "(at the session's 1 kHz, so ±1 ms)",
    )

    # 4a. Never two commanders: arm-a is held (through the proxy); every server refuses another.
    refused = []
    for c in direct:
        try:
            with c.teleop("arm-a", seed=Q0) as x:
                x.command(p0, dt=0.001, timeout=5)
            refused.append(None)
        except ElbowroomError as e:
            refused.append(e.code)
    check(
        "a held robot is refused on every server",
        all(r == grpc.StatusCode.FAILED_PRECONDITION for r in refused),
        f"{[r.name if r else 'ACCEPTED' for r in refused]}",
    )

    # 3. Kill the server holding the stream, with world changes being acknowledged meanwhile.
    acks, ack_errors = [], []
    stop_w = threading.Event()

    def world_writer():
        i = 0
        while not stop_w.is_set():
            name = f"u{i}"
            try:
                v = front.update_world("acks", add=[cuboid(name, Pose((4.0, 0.0, 0.01 * i)), (0.01, 0.01, 0.01))]).version
                acks.append((name, v))
            except ElbowroomError as e:
                ack_errors.append(e.code.name)
            i += 1
            time.sleep(0.01)

    front.put_world("acks")
    w = threading.Thread(target=world_writer, daemon=True)
    w.start()
    time.sleep(0.5)
    killed_at = time.perf_counter()
    os.kill(pids[host], signal.SIGKILL)
    s.ended.wait(timeout=10)
    code = s.error.code if isinstance(s.error, ElbowroomError) else s.error
    last_q = s.last_q()
    k_next = s.k
    check(
        "a stream on a killed server ends UNAVAILABLE",
        code == grpc.StatusCode.UNAVAILABLE,
        f"server {host + 1} killed; the stream ended {getattr(code, 'name', code)!s} after "
        f"{(time.perf_counter() - killed_at)*1e3:.0f} ms ({s.error})",
    )
    s.close()
    # Reconnect through the proxy, seeded from the last solution; a dead server's lease expires
    # within its time to live, until then the robot is refused (never two commanders).
    t0 = time.perf_counter()
    before = starts(logs, "arm-a")
    tries, refusals = 0, set()
    while True:
        tries += 1
        try:
            s2 = Stream(front, "arm-a", p0, k0=k_next, seed=list(last_q)).start()
            break
        except ElbowroomError as e:
            refusals.add(e.code.name)
            if time.perf_counter() - t0 > 10:
                check("reconnect through the proxy", False, f"refused for 10 s: {e}")
            time.sleep(0.05)
    back = time.perf_counter() - t0
    time.sleep(1.0)
    first_q = s2.replies[0][1].solution.q
    jump = float(np.max(np.abs(first_q - last_q)))
    step, moved = continuity(s2.replies)
    new_host = opened_on(logs, "arm-a", before)
    check(
        "the client reconnects through the proxy and continues with continuity",
        s2.error is None and new_host not in (None, host) and jump < 0.05 and step < 0.05 and moved,
        f"back after {back*1e3:.0f} ms ({tries} tries, refused meanwhile: {sorted(refusals) or 'none'}) "
        f"on server {new_host + 1 if new_host is not None else '?'}; first step from the last solution {jump:.4f} rad, largest "
        f"step since {step:.4f} rad",
    )
    stop_w.set()
    w.join(timeout=5)
    survivors = [i for i in range(3) if i != host]
    lost = {}
    for i in survivors:
        info = direct[i].get_world("acks", geometry=True)
        names = {o.name for o in info.geometry.obstacles}
        lost[i] = [n for n, _ in acks if n not in names]
        v_max = max(v for _, v in acks)
        lost[i] += ["version"] if info.version < v_max else []
    check(
        "no acknowledged world change lost",
        all(not l for l in lost.values()) and len(acks) > 10,
        f"{len(acks)} changes acknowledged around the kill ({len(ack_errors)} refused: "
        f"{sorted(set(ack_errors)) or 'none'}), all present on servers {[i + 1 for i in survivors]}",
    )

    # 4b. Still one commander: the other survivor refuses; its take-over ends the holder first.
    other = [i for i in survivors if i != new_host][0]
    try:
        with direct[other].teleop("arm-a", seed=Q0) as x:
            x.command(p0, dt=0.001, timeout=5)
        refused = None
    except ElbowroomError as e:
        refused = e.code
    # The holder directly on its server (through HAProxy 2.6 the ABORTED trailers of a stream
    # whose request side is still open arrive as a reset instead: README "A fleet of servers").
    q_last, k_last = list(s2.last_q()), s2.k
    s2.close()
    s2 = Stream(direct[new_host], "arm-a", p0, k0=k_last, seed=q_last).start()
    time.sleep(0.3)
    t0 = time.perf_counter()
    taker = direct[other].teleop("arm-a", seed=list(s2.last_q()), take_over=True)
    r = taker.command(circle(p0, s2.k), dt=0.001, timeout=10)
    granted = time.perf_counter()
    s2.ended.wait(timeout=5)
    ended_code = s2.error.code if isinstance(s2.error, ElbowroomError) else s2.error
    with s2.lock:
        last_reply = s2.replies[-1][0]
    taker.close()
    s2.close()
    check(
        "take-over from another server ends the holder (ABORTED) before the taker commands",
        refused == grpc.StatusCode.FAILED_PRECONDITION
        and ended_code == grpc.StatusCode.ABORTED
        and last_reply < granted
        and r.solution.q is not None,
        f"refused without take_over: {getattr(refused, 'name', refused)}; the holder ended "
        f"{getattr(ended_code, 'name', ended_code)} ({s2.error}), its last reply {(granted - last_reply)*1e3:.0f} ms "
        f"before the taker's first; take-over took {(granted - t0)*1e3:.0f} ms",
    )
    print(f"{len(PASSED)} passed, 0 failed")


if __name__ == "__main__":
    main()
