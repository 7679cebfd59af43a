"""A Teleoperate stream for the browser check: a world with named obstacles, 3 s of commands at
100 Hz around them, then one JSON line with the last reply, and the stream kept open (the page
reads a live session) until stdin closes.

    python stream.py HOST:PORT
"""

import json
import math
import sys
import time

from elbowroom import Client, ball, cuboid, cylinder, plane

WORLD = "web-cell"


def main(addr):
    q_now = [0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]
    with Client(addr).wait_ready() as c:
        fk = c.fk("iiwa14", q_now)
        p = fk.pose.position
        obstacles = [
            cuboid("table", (p[0], p[1], p[2] - 0.16), (0.3, 0.3, 0.01)),
            ball("lamp", (p[0] - 0.25, p[1] + 0.35, p[2] + 0.25), 0.06),
            cylinder("post", (p[0] - 0.45, p[1] - 0.3, 0.4), 0.4, 0.05),
        ]
        c.put_world(WORLD, planes=[plane((0.0, -1.0, 0.0), 0.6)], obstacles=obstacles)
        with c.teleop("iiwa14", world=WORLD, seed=q_now, session_timeout=60) as session:
            began = time.monotonic()
            for k in range(1, 301):
                t = 0.01 * k
                target = fk.pose.translated(
                    0.06 * (math.cos(math.pi * t) - 1), 0.06 * math.sin(math.pi * t), -0.025 * t
                )
                reply = session.command(target, dt=0.01)
                # Real time, so the page's strip spans seconds as on a robot.
                time.sleep(max(0.0, began + t - time.monotonic()))
            s = reply.solution
            print(
                json.dumps(
                    {
                        "seq": reply.seq,
                        "outcome": s.outcome,
                        "alpha": s.alpha,
                        "obstacles": len(obstacles),
                        "world": WORLD,
                    }
                ),
                flush=True,
            )
            # The session stays open (and silent) until the checker is done.
            sys.stdin.read()


if __name__ == "__main__":
    main(sys.argv[1])
