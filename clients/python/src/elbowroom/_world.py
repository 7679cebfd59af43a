"""Planes and obstacles as messages, with the same meaning as in a world file."""

from ._pose import Pose, vec3
from .v1 import elbowroom_pb2 as pb


def plane(normal, offset):
    """The half-space normal . x + offset >= 0 is safe (world frame). `normal` need not be
    unit: the plane lies |offset| / |normal| metres from the world origin."""
    return pb.Plane(normal=vec3(normal), offset=float(offset))


def plane_through(p1, p2, p3, safe_point=None):
    """The plane through three points (world frame, metres); the side holding `safe_point`
    (default: the world origin) is safe."""
    m = pb.Plane(points=[vec3(p1), vec3(p2), vec3(p3)])
    if safe_point is not None:
        m.safe_point.CopyFrom(vec3(safe_point))
    return m


def _obstacle(name, pose, **shape):
    pose = pose if isinstance(pose, Pose) else Pose(pose)
    return pb.Obstacle(name=name, world_from_shape=pose.to_pb(), **shape)


def ball(name, center, radius):
    """A sphere of `radius` metres at `center` (world frame)."""
    return _obstacle(name, Pose(center), ball=pb.Obstacle.Ball(radius=float(radius)))


def cuboid(name, pose, half_extents):
    """A box of `half_extents` (x, y, z) metres, centred on `pose` (a Pose or a position)."""
    return _obstacle(name, pose, cuboid=pb.Obstacle.Cuboid(half_extents=vec3(half_extents)))


def capsule(name, pose, half_height, radius):
    """A capsule whose core runs along the shape's z from -half_height to half_height."""
    return _obstacle(
        name, pose, capsule=pb.Obstacle.Capsule(half_height=float(half_height), radius=float(radius))
    )


def cylinder(name, pose, half_height, radius):
    """A solid cylinder along the shape's z."""
    return _obstacle(
        name, pose, cylinder=pb.Obstacle.Cylinder(half_height=float(half_height), radius=float(radius))
    )


def half_space(name, pose, normal):
    """The solid half-space behind the plane through the pose's origin; `normal` (shape frame)
    points out of the solid, into free space."""
    return _obstacle(name, pose, half_space=pb.Obstacle.HalfSpace(normal=vec3(normal)))
