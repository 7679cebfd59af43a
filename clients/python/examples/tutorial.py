"""The README's five-minute tutorial, as one script: IK, a stream, a world with a table, and what
the outcomes mean. CI runs it against a served instance.

    python examples/tutorial.py [HOST:PORT]
"""

import sys

from elbowroom import Client, cuboid


def main(addr):
    with Client(addr).wait_ready() as c:
        # 1. One IK call: the flange pose of a configuration, then every branch's joints at
        #    the same elbow angle.
        q_now = [0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]
        fk = c.fk("iiwa14", q_now)
        for s in c.ik("iiwa14", fk.pose, fk.alpha):
            print(f"branch {s.branch}: within limits {s.within_limits}")

        # 2. A stream: seeded with the robot's current joints, 1 cm down in 100 steps of 10 ms.
        with c.teleop("iiwa14", seed=q_now) as session:
            for k in range(1, 101):
                reply = session.command(fk.pose.translated(dz=-0.0001 * k), dt=0.01)
            print("stream:", reply.solution.outcome, reply.solution.q.round(3).tolist())

        # 3. A world with a table 12 cm below the flange: the arm keeps its safety distance.
        c.put_world(
            "tutorial-cell",
            obstacles=[cuboid("table", fk.pose.translated(dz=-0.12), (0.3, 0.3, 0.01))],
        )
        with c.teleop("iiwa14", world="tutorial-cell", seed=q_now) as session:
            outcomes, last_ok = [], None
            for k in range(1, 101):
                r = session.command(fk.pose.translated(dz=-0.002 * k), dt=0.01)
                outcomes.append(r.solution.outcome)
                if r.solution.ok:
                    last_ok = r.solution
            # 4. The outcomes say what the robot should do: `ok` → command `q`; anything else →
            #    `q` is the last safe configuration, so hold it (here the target sinks into the
            #    table: once the hand would come too close, the answers hold).
            print("with the table:", {o: outcomes.count(o) for o in sorted(set(outcomes))})
            print(f"last ok: clearance to the table {last_ok.min_clearance:.4f} m (>= 0.02)")
            assert last_ok.min_clearance >= 0.02 - 1e-9
        c.delete_world("tutorial-cell")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")
