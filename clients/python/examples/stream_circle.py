"""Teleoperation: stream a 5 cm circle of flange positions at 100 Hz to the iiwa 14, with the
session seeded at the robot's current joints, and print what came back.

    python examples/stream_circle.py [HOST:PORT]
"""

import collections
import math
import sys

import numpy as np

from elbowroom import Client


def main(addr):
    q_now = [0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]  # what a real robot would report
    with Client(addr).wait_ready() as c:
        start = c.fk("iiwa14", q_now).pose
        outcomes = collections.Counter()
        worst = 0.0
        # A real robot's session starts where the robot is: seed = its current joints.
        with c.teleop("iiwa14", seed=q_now) as session:
            for k in range(200):
                t = 0.01 * k
                target = start.translated(0.05 * (math.cos(math.pi * t) - 1), 0.05 * math.sin(math.pi * t))
                reply = session.command(target, dt=0.01)
                outcomes[reply.solution.outcome] += 1
                if reply.solution.ok:
                    reached = c.fk("iiwa14", reply.solution.q).pose
                    worst = max(worst, float(np.linalg.norm(reached.position - target.position)))
        print(f"200 commands: {dict(outcomes)}; largest flange error of an ok answer {worst:.1e} m")
        assert outcomes["ok"] > 0 and worst < 1e-9


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")
