"""A world with a table and a wall, and a path planned across it: every waypoint's outcome and
its clearance to the obstacles.

    python examples/planned_path.py [HOST:PORT]
"""

import collections
import sys

from elbowroom import Client, cuboid, plane


def main(addr):
    q_now = [0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]
    with Client(addr).wait_ready() as c:
        c.put_world(
            "example-cell",
            # The wall x <= 1.0 m: the half-space -x + 1 >= 0 is safe.
            planes=[plane((-1.0, 0.0, 0.0), 1.0)],
            # A table top 0.3 m below the flange, in front of the robot.
            obstacles=[cuboid("table", (0.7, 0.0, 0.25), (0.3, 0.5, 0.02))],
        )
        start = c.fk("iiwa14", q_now).pose
        poses = [start.translated(dy=0.004 * k) for k in range(50)]
        plan = c.plan_path("iiwa14", poses, dt=0.02, start=q_now, world="example-cell")
        print(dict(collections.Counter(w.outcome for w in plan)))
        for k, w in enumerate(plan[::10]):
            c_min = "-" if w.min_clearance is None else f"{w.min_clearance:.3f} m"
            print(f"waypoint {10 * k}: {w.outcome}, clearance {c_min}")
        assert all(w.ok for w in plan)
        c.delete_world("example-cell")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")
