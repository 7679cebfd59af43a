"""Forward and inverse kinematics of the iiwa 14: one configuration's flange pose, then every IK
branch at that pose and elbow angle.

    python examples/ik.py [HOST:PORT]      # a running `elbowroom serve` (default 127.0.0.1:50051)
"""

import sys

import numpy as np

from elbowroom import Client


def main(addr):
    with Client(addr).wait_ready() as c:
        q = [0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.0]
        fk = c.fk("iiwa14", q)
        print("flange pose (base frame):\n", np.round(fk.pose.matrix(), 6))
        print(f"elbow angle {fk.alpha:.6f} rad, branch {fk.branch}")
        for s in c.ik("iiwa14", fk.pose, fk.alpha):
            flag = "" if s.within_limits else "  (outside the joint limits)"
            print(f"branch {s.branch}: {np.round(s.q, 6).tolist()}{flag}")
        own = next(s for s in c.ik("iiwa14", fk.pose, fk.alpha) if s.branch == fk.branch)
        assert np.allclose(own.q, q, atol=1e-9), own.q
        print("branch", fk.branch, "gives back the configuration")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")
