"""The Python client against a served instance, every answer checked with geometry written here.

    ELBOWROOM_ADDR=127.0.0.1:50051 python -m unittest discover -s clients/python/tests -v

Forward kinematics is a plain product of DH matrices from the robot's published parameters
(`DescribeRobot`); planes are taken from the numbers the test sent; box clearance is found by
golden-section search on the box's signed distance. Nothing is taken from the server's own
figures except what is being checked.
"""

import math
import os
import pathlib
import subprocess
import sys
import time
import unittest

import grpc
import numpy as np

from elbowroom import Client, ElbowroomError, Pose, cuboid, plane

ADDR = os.environ.get("ELBOWROOM_ADDR", "127.0.0.1:50051")
EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
TOL = 1e-9
SAFETY = 0.02  # the server's default safety distance, metres


def dh(theta, a, alpha, d):
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]])


class Arm:
    """A robot's kinematics from its published parameters."""

    def __init__(self, info):
        self.info = info
        self.rows = [(r.a, r.alpha, r.d) for r in info.dh]
        self.world_from_base = Pose.from_pb(info.world_from_base).matrix()
        self.flange_from_tool = Pose.from_pb(info.flange_from_tool).matrix()
        self.radii = (info.upper_arm_radius, info.forearm_radius, info.hand_radius)

    def frames(self, q):
        t, out = np.eye(4), []
        for i, (a, alpha, d) in enumerate(self.rows):
            theta = self.info.joint_sign[i] * q[i] + self.info.joint_offset[i]
            t = t @ dh(theta, a, alpha, d)
            out.append(t)
        return out

    def flange(self, q):
        return self.frames(q)[6]

    def capsules(self, q):
        """(a, b, radius) of the upper arm, forearm and hand, world frame."""
        f = self.frames(q)
        w = self.world_from_base
        s, e, wr, tool = (w @ m[:, 3] for m in (f[0], f[2], f[4], f[6] @ self.flange_from_tool))
        return [(s[:3], e[:3], self.radii[0]), (e[:3], wr[:3], self.radii[1]), (wr[:3], tool[:3], self.radii[2])]


def golden_min(f, lo=0.0, hi=1.0, iterations=90):
    g = (math.sqrt(5) - 1) / 2
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(iterations):
        if f1 <= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = f(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = f(x2)
    return min(f(0.0), f(1.0), f1, f2)


def box_clearance(a, b, r, center, half):
    """Signed distance from the capsule a-b (radius r) to an axis-aligned box."""

    def sdf(t):
        p = np.abs(a + (b - a) * t - center) - half
        return np.linalg.norm(np.maximum(p, 0.0)) + min(p.max(), 0.0)

    return golden_min(sdf) - r


TABLE = (np.array([0.7, 0.0, 0.25]), np.array([0.3, 0.5, 0.02]))
WALL = (np.array([-2.0, 0.0, 0.0]), 2.0)  # -2x + 2 >= 0: x <= 1 m, with a non-unit normal


def check_safe(arm, q, pose, test):
    """An OK configuration: its flange is at `pose`, and every link keeps clear of the wall and
    the table by its radius plus the safety distance (world frame)."""
    f = arm.flange(q)
    test.assertLess(np.abs(f - pose.matrix()).max(), TOL)
    for j in range(7):
        test.assertGreaterEqual(q[j], arm.info.lower_limits[j])
        test.assertLessEqual(q[j], arm.info.upper_limits[j])
    n, d = WALL
    for a, b, r in arm.capsules(q):
        for p in (a, b):
            test.assertGreaterEqual((n @ p + d) / np.linalg.norm(n), r + SAFETY - TOL)
        test.assertGreaterEqual(box_clearance(a, b, r, *TABLE), SAFETY - TOL)


class ClientTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.c = Client(ADDR).wait_ready()
        cls.arm = Arm(cls.c.describe("iiwa14"))
        cls.q0 = [0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]
        cls.c.put_world("python-cell", planes=[plane(*WALL)], obstacles=[cuboid("table", *TABLE)])

    @classmethod
    def tearDownClass(cls):
        cls.c.delete_world("python-cell")
        cls.c.close()

    def test_robots_are_listed(self):
        names = [r.name for r in self.c.robots()]
        self.assertIn("iiwa14", names)
        self.assertIn("paper", names)

    def test_fk_and_every_ik_branch_by_independent_fk(self):
        q = [0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.0]
        fk = self.c.fk("iiwa14", q)
        self.assertLess(np.abs(fk.pose.matrix() - self.arm.flange(q)).max(), TOL)
        sols = self.c.ik("iiwa14", fk.pose, fk.alpha)
        self.assertEqual(sorted(s.branch for s in sols), list(range(8)))
        for s in sols:
            self.assertLess(np.abs(self.arm.flange(s.q) - fk.pose.matrix()).max(), TOL)
        own = next(s for s in sols if s.branch == fk.branch)
        self.assertLess(np.abs(own.q - q).max(), TOL)

    def test_poses_convert_both_ways(self):
        m = self.arm.flange([0.3, -0.4, 0.5, -1.0, 0.2, 0.7, -0.6])
        p = Pose.from_matrix(m)
        self.assertLess(np.abs(p.matrix() - m).max(), 1e-12)
        self.assertLess(np.abs(Pose.from_pb(p.to_pb()).matrix() - m).max(), 1e-12)
        with self.assertRaises(ValueError):
            Pose.from_matrix(np.diag([1.0, 2.0, 1.0, 1.0]))

    def test_a_refused_request_names_the_field(self):
        bad = Pose((0.5, 0.0, 0.5))
        bad.quaternion = np.array([0.0, 0.0, 0.0, 1.01])  # bypass normalisation: off unit
        with self.assertRaises(ElbowroomError) as e:
            self.c.ik("iiwa14", bad, 0.0)
        self.assertEqual(e.exception.field, "base_from_flange.rotation")
        with self.assertRaises(ElbowroomError) as e:
            self.c.describe("no-such-robot")
        self.assertEqual(e.exception.code.name, "NOT_FOUND")

    def test_a_stream_is_safe_and_in_order(self):
        start = self.c.fk("iiwa14", self.q0).pose
        ok = 0
        with self.c.teleop("iiwa14", world="python-cell", seed=self.q0) as s:
            # Pipelined: ten commands sent before any reply is read.
            targets = [start.translated(dx=0.01 * k, dz=-0.012 * k) for k in range(1, 11)]
            seqs = [s.send(t, dt=0.05) for t in targets]
            replies = [s.recv() for _ in seqs]
            self.assertEqual([r.seq for r in replies], seqs)
            for t, r in zip(targets, replies):
                if r.solution.ok:
                    ok += 1
                    check_safe(self.arm, r.solution.q, t, self)
            bad = s.command(start, dt=float("nan"))
            self.assertEqual(bad.solution.outcome, "invalid_command")
            self.assertTrue(bad.error.startswith("command.dt"), bad.error)
            version = s.update_world(add=[cuboid("box", (0.3, 0.6, 0.2), (0.05, 0.05, 0.05))])
            self.assertGreater(version, 0)
        self.assertGreater(ok, 0)

    def test_a_silent_session_ends_after_its_timeout(self):
        pose = self.c.fk("iiwa14", self.q0).pose
        with self.c.teleop("iiwa14", seed=self.q0, session_timeout=0.3) as s:
            self.assertTrue(s.command(pose, dt=0.01).solution.moves)
            time.sleep(1.0)
            with self.assertRaises(ElbowroomError) as e:
                s.command(pose, dt=0.01, timeout=10)
            self.assertEqual(e.exception.code, grpc.StatusCode.DEADLINE_EXCEEDED)
            self.assertIn("session_timeout", str(e.exception))

    def test_a_planned_path_is_safe(self):
        start = self.c.fk("iiwa14", self.q0).pose
        poses = [start.translated(dy=0.004 * k, dz=-0.002 * k) for k in range(40)]
        plan = self.c.plan_path("iiwa14", poses, dt=0.02, start=self.q0, world="python-cell")
        self.assertEqual(len(plan), 40)
        oks = [w for w in plan if w.ok]
        self.assertGreater(len(oks), 20)
        for p, w in zip(poses, plan):
            if w.ok:
                check_safe(self.arm, w.q, p, self)

    def test_the_examples_run(self):
        for name in ("ik.py", "stream_circle.py", "planned_path.py", "tutorial.py"):
            r = subprocess.run([sys.executable, str(EXAMPLES / name), ADDR], capture_output=True, text=True, timeout=120)
            self.assertEqual(r.returncode, 0, f"{name}:\n{r.stdout}\n{r.stderr}")


if __name__ == "__main__":
    unittest.main()
