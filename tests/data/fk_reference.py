"""Regenerate or check `fk_reference_paper_arm.csv`: forward kinematics of the paper's arm.

The arm of Wang, Jia, Xi & Buether (Table I): standard DH, all a_i = 0,
alpha = -90, 90, -90, 90, -90, 90, 0 deg, d = 0.300, 0, 0.328, 0, 0.2765, 0, 0.380 m.
200 joint vectors uniform in [-pi, pi]^7 from numpy's default_rng(12345); each row is q1..q7
(rad) and the base-to-flange pose as a 4x4 matrix, row-major (T11..T44), metres.

The poses are the textbook product of 4x4 DH matrices in numpy, written here independently of
elbowroom. When roboticstoolbox-python is installed, its DHRobot is checked against the same
rows too (the committed file was computed with it, version 1.5.0, and agrees bit for bit).

    python3 tests/data/fk_reference.py            # check the committed file (needs numpy)
    python3 tests/data/fk_reference.py --write    # rewrite it
"""

import math
import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
CSV = HERE / "fk_reference_paper_arm.csv"
ALPHA = np.radians([-90, 90, -90, 90, -90, 90, 0])
D = [0.300, 0.0, 0.328, 0.0, 0.2765, 0.0, 0.380]


def dh(theta, d, alpha):
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [[ct, -st * ca, st * sa, 0.0], [st, ct * ca, -ct * sa, 0.0], [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]]
    )


def fk(q):
    t = np.eye(4)
    for i in range(7):
        t = t @ dh(q[i], D[i], ALPHA[i])
    return t


def rows():
    qs = np.random.default_rng(12345).uniform(-np.pi, np.pi, (200, 7))
    return [(q, fk(q)) for q in qs]


def main():
    header = "q1,q2,q3,q4,q5,q6,q7," + ",".join(f"T{r}{c}" for r in range(1, 5) for c in range(1, 5))
    data = rows()
    if "--write" in sys.argv:
        lines = [header] + [",".join(repr(float(x)) for x in [*q, *t.flatten()]) for q, t in data]
        CSV.write_text("\n".join(lines) + "\n")
        print(f"wrote {CSV} ({len(data)} rows)")
        return
    committed = [list(map(float, line.split(","))) for line in CSV.read_text().splitlines()[1:]]
    assert len(committed) == len(data), f"{len(committed)} rows, expected {len(data)}"
    worst_q = max(abs(a - b) for row, (q, _) in zip(committed, data) for a, b in zip(row[:7], q))
    worst_t = max(abs(a - b) for row, (_, t) in zip(committed, data) for a, b in zip(row[7:], t.flatten()))
    print(f"numpy DH product vs committed file: q within {worst_q:.1e} rad, T within {worst_t:.1e}")
    assert worst_q == 0.0 and worst_t <= 1e-15
    try:
        import roboticstoolbox as rtb
    except ImportError:
        print("roboticstoolbox-python not installed: its cross-check skipped")
        return
    robot = rtb.DHRobot([rtb.RevoluteDH(d=D[i], a=0.0, alpha=ALPHA[i]) for i in range(7)])
    worst = max(np.abs(robot.fkine(q).A - t).max() for q, t in data)
    print(f"roboticstoolbox {rtb.__version__} vs numpy: T within {worst:.1e}")
    assert worst <= 1e-15


if __name__ == "__main__":
    main()
