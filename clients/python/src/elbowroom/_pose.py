"""Rigid poses: position (metres) and unit quaternion (x, y, z, w)."""

import math

import numpy as np

from .v1 import elbowroom_pb2 as pb


class Pose:
    """A rigid transform `a_from_b`: a point p_b maps to R p_b + position."""

    __slots__ = ("position", "quaternion")

    def __init__(self, position=(0.0, 0.0, 0.0), quaternion=(0.0, 0.0, 0.0, 1.0)):
        self.position = np.asarray(position, dtype=float).reshape(3)
        q = np.asarray(quaternion, dtype=float).reshape(4)
        n = np.linalg.norm(q)
        if not (math.isfinite(n) and n > 0.0):
            raise ValueError(f"quaternion {q} has no direction")
        self.quaternion = q / n

    @classmethod
    def from_matrix(cls, m):
        """From a 4x4 homogeneous matrix (any nested sequence or array); the rotation block
        must be orthonormal to 1e-6."""
        m = np.asarray(m, dtype=float)
        if m.shape != (4, 4):
            raise ValueError(f"a pose matrix is 4x4, got shape {m.shape}")
        r = m[:3, :3]
        if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0.0:
            raise ValueError("the rotation block is not a rotation to 1e-6")
        return cls(m[:3, 3], _quaternion_of(r))

    def rotation(self):
        """The 3x3 rotation matrix."""
        x, y, z, w = self.quaternion
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )

    def matrix(self):
        """The 4x4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.rotation()
        m[:3, 3] = self.position
        return m

    def __matmul__(self, other):
        return Pose.from_matrix(self.matrix() @ other.matrix())

    def translated(self, dx=0.0, dy=0.0, dz=0.0):
        """The same rotation, moved by (dx, dy, dz) metres in the outer frame."""
        return Pose(self.position + np.array([dx, dy, dz]), self.quaternion)

    def to_pb(self):
        p, q = self.position, self.quaternion
        return pb.Pose(
            translation=pb.Vec3(x=p[0], y=p[1], z=p[2]),
            rotation=pb.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    @classmethod
    def from_pb(cls, m):
        t, r = m.translation, m.rotation
        return cls((t.x, t.y, t.z), (r.x, r.y, r.z, r.w))

    def __repr__(self):
        p, q = self.position, self.quaternion
        return f"Pose(position={p.tolist()}, quaternion={q.tolist()})"


def _quaternion_of(r):
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0.0:
        s = 2.0 * math.sqrt(1.0 + t)
        return np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s])
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
    q = np.zeros(4)
    q[i] = 0.25 * s
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    q[3] = (r[k, j] - r[j, k]) / s
    return q


def vec3(v):
    """A 3-vector as a message."""
    x, y, z = (float(c) for c in v)
    return pb.Vec3(x=x, y=y, z=z)
