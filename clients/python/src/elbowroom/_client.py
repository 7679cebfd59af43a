"""The unary services: robots, kinematics, redundancy, worlds."""

import grpc
import numpy as np

from ._errors import call
from ._pose import Pose
from .v1 import elbowroom_pb2 as pb
from .v1 import elbowroom_pb2_grpc as rpc


def outcome_name(value):
    """`OUTCOME_WRIST_UNSAFE` (or its number) as `wrist_unsafe`, the CLI's spelling."""
    return pb.Outcome.Name(value).removeprefix("OUTCOME_").lower()


class FkResult:
    """Forward kinematics of one configuration: `pose` (base_from_flange), `tool`
    (base_from_tool), `alpha` (the elbow angle, rad) and `branch` (0..7)."""

    def __init__(self, m):
        self.pose = Pose.from_pb(m.base_from_flange)
        self.tool = Pose.from_pb(m.base_from_tool)
        self.alpha = m.alpha
        self.branch = m.branch

    def __repr__(self):
        return f"FkResult(pose={self.pose}, alpha={self.alpha}, branch={self.branch})"


class IkSolution:
    """One IK branch: `q` (7 joints, rad, robot convention), `within_limits`, `singular`."""

    def __init__(self, m):
        self.branch = m.branch
        self.q = np.array(m.q)
        self.within_limits = m.within_limits
        self.singular = m.singular

    def __repr__(self):
        return f"IkSolution(branch={self.branch}, q={self.q.tolist()})"


class Solution:
    """A resolver answer. `outcome` is the lower-case name (`ok`, `unreachable`, ...); `q` is
    the configuration to command (the new one when `ok`, else the last safe one; None before
    any), with its `alpha` and `branch`; `world_version` the version of the world it was
    resolved against; `diagnostics` is the message (arcs, clearance, margins)."""

    def __init__(self, m):
        self.outcome = outcome_name(m.outcome)
        self.q = np.array(m.q) if len(m.q) else None
        self.alpha = m.alpha if m.HasField("alpha") else None
        self.branch = m.branch if m.HasField("branch") else None
        self.diagnostics = m.diagnostics
        self.world_version = m.diagnostics.world_version

    @property
    def ok(self):
        return self.outcome == "ok"

    @property
    def moves(self):
        """Whether `q` is a new configuration to command: `ok`, or `tracking` (exact, safe and
        within every limit, part of the way to the target). Otherwise hold `q`."""
        return self.outcome in ("ok", "tracking")

    @property
    def min_clearance(self):
        """The smallest link-obstacle clearance (metres), None without obstacles."""
        d = self.diagnostics
        return d.min_clearance.value if d.HasField("min_clearance") else None

    def __repr__(self):
        q = None if self.q is None else self.q.tolist()
        return f"Solution(outcome={self.outcome!r}, q={q}, alpha={self.alpha})"


class Waypoint:
    """One waypoint of a plan: `outcome`, `q` (None when no safe configuration), `alpha`,
    `min_clearance` (metres or None)."""

    def __init__(self, m):
        self.outcome = outcome_name(m.outcome)
        self.q = np.array(m.q) if len(m.q) else None
        self.alpha = m.alpha if m.HasField("alpha") else None
        self.min_clearance = m.min_clearance.value if m.HasField("min_clearance") else None

    @property
    def ok(self):
        return self.outcome == "ok"

    def __repr__(self):
        q = None if self.q is None else self.q.tolist()
        return f"Waypoint(outcome={self.outcome!r}, q={q})"


def _options(safety_distance=None, alpha_rate=None):
    if safety_distance is None and alpha_rate is None:
        return None
    o = pb.ResolverOptions()
    if safety_distance is not None:
        o.safety_distance = safety_distance
    if alpha_rate is not None:
        o.alpha_rate = alpha_rate
    return o


class Client:
    """A connection to `elbowroom serve`.

    `target` is `host:port`; `token` is sent as `authorization: Bearer <token>`; `tls_ca` (PEM
    bytes or a path) switches to TLS, trusting that certificate. Every call takes `timeout`
    seconds at most (the gRPC deadline). Use as a context manager, or call `close()`.
    """

    def __init__(self, target="127.0.0.1:50051", token=None, tls_ca=None, timeout=30.0):
        if tls_ca is not None:
            if not isinstance(tls_ca, bytes):
                with open(tls_ca, "rb") as f:
                    tls_ca = f.read()
            self.channel = grpc.secure_channel(target, grpc.ssl_channel_credentials(tls_ca))
        else:
            self.channel = grpc.insecure_channel(target)
        self.metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self.timeout = timeout
        self.robots_stub = rpc.RobotsStub(self.channel)
        self.kinematics_stub = rpc.KinematicsStub(self.channel)
        self.redundancy_stub = rpc.RedundancyStub(self.channel)
        self.worlds_stub = rpc.WorldsStub(self.channel)
        self.teleop_stub = rpc.TeleopStub(self.channel)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self.channel.close()

    def wait_ready(self, timeout=10.0):
        """Blocks until the server answers (or raises `grpc.FutureTimeoutError`)."""
        grpc.channel_ready_future(self.channel).result(timeout=timeout)
        return self

    def _call(self, method, request, timeout=None):
        return call(method, request, metadata=self.metadata, timeout=timeout or self.timeout)

    # Robots --------------------------------------------------------------------------------

    def robots(self):
        """The robots this client may use (`RobotInfo` messages)."""
        return list(self._call(self.robots_stub.ListRobots, pb.ListRobotsRequest()).robots)

    def describe(self, robot):
        """One robot's parameters (`RobotInfo`)."""
        return self._call(self.robots_stub.DescribeRobot, pb.DescribeRobotRequest(robot=robot))

    # Kinematics ----------------------------------------------------------------------------

    def fk(self, robot, q):
        """Forward kinematics of one configuration (7 joints, rad)."""
        return self.fk_batch(robot, [q])[0]

    def fk_batch(self, robot, qs):
        """Forward kinematics of several configurations, in order."""
        req = pb.ForwardKinematicsRequest(
            robot=robot, configurations=[pb.Joints(q=[float(x) for x in q]) for q in qs]
        )
        return [FkResult(r) for r in self._call(self.kinematics_stub.ForwardKinematics, req).results]

    def ik(self, robot, pose, alpha, branch=None):
        """IK at elbow angle `alpha` (rad): the solutions of all eight branches, or of `branch`;
        an empty list when the pose is out of reach."""
        req = pb.InverseKinematicsRequest(robot=robot, base_from_flange=pose.to_pb(), alpha=alpha)
        if branch is not None:
            req.branch = branch
        r = self._call(self.kinematics_stub.InverseKinematics, req)
        return [IkSolution(s) for s in r.solutions] if r.reachable else []

    def elbow_angle(self, robot, q):
        """α_E of a configuration, rad."""
        req = pb.ElbowAngleRequest(robot=robot, q=[float(x) for x in q])
        return self._call(self.kinematics_stub.ElbowAngle, req).alpha

    # Redundancy ----------------------------------------------------------------------------

    def resolve(self, robot, pose, dt, state=None, world="", preferred_alpha=None, **options):
        """Resolves one pose statelessly; returns `(Solution, state)`: pass `state` back with
        the next pose (None until a safe solution exists). `options`: `safety_distance` (m),
        `alpha_rate` (rad/s)."""
        req = pb.ResolveRequest(robot=robot, base_from_flange=pose.to_pb(), dt=dt, world=world)
        if state is not None:
            req.state.CopyFrom(state)
        if preferred_alpha is not None:
            req.preferred_alpha = preferred_alpha
        o = _options(**options)
        if o is not None:
            req.options.CopyFrom(o)
        r = self._call(self.redundancy_stub.Resolve, req)
        return Solution(r.solution), (r.state if r.HasField("state") else None)

    def plan_path(self, robot, poses, dt, start=None, world="", samples=0, timeout=None, **options):
        """Plans the elbow angle over a whole path of poses `dt` seconds apart (a number, or
        one per pose); `start` (7 joints) fixes the branch. Returns one `Waypoint` per pose."""
        dts = [dt] * len(poses) if isinstance(dt, (int, float)) else list(dt)
        req = pb.PlanPathRequest(
            robot=robot,
            waypoints=[pb.PathPoint(base_from_flange=p.to_pb(), dt=d) for p, d in zip(poses, dts)],
            start=[] if start is None else [float(x) for x in start],
            world=world,
            samples=samples,
        )
        o = _options(**options)
        if o is not None:
            req.options.CopyFrom(o)
        r = self._call(self.redundancy_stub.PlanPath, req, timeout)
        return [Waypoint(w) for w in r.waypoints]

    # Worlds --------------------------------------------------------------------------------

    def put_world(self, name, planes=(), obstacles=()):
        """Creates or replaces world `name` (see `plane`, `ball`, `cuboid`, ...); returns its
        `WorldInfo` (with the new version)."""
        req = pb.PutWorldRequest(world=name, planes=list(planes), obstacles=list(obstacles))
        return self._call(self.worlds_stub.PutWorld, req)

    def update_world(self, name, add=(), planes=None, clear=False):
        """Adds obstacles to world `name`; `planes` (a list) replaces its planes; `clear`
        removes every obstacle first."""
        req = pb.UpdateWorldRequest(world=name, add_obstacles=list(add), clear_obstacles=clear)
        if planes is not None:
            req.replace_planes = True
            req.planes.extend(planes)
        return self._call(self.worlds_stub.UpdateWorld, req)

    def get_world(self, name, geometry=False):
        """World `name`'s `WorldInfo`; with `geometry`, its planes and obstacles too."""
        req = pb.GetWorldRequest(world=name, include_geometry=geometry)
        return self._call(self.worlds_stub.GetWorld, req)

    def delete_world(self, name):
        self._call(self.worlds_stub.DeleteWorld, pb.DeleteWorldRequest(world=name))

    # Teleoperation -------------------------------------------------------------------------

    def teleop(self, robot, world="", seed=None, session_timeout=None, take_over=False, **options):
        """Opens a Teleoperate session (see `Teleop`). `seed` is the robot's current joints:
        give it for a real robot, so the session starts where the robot is. `session_timeout`
        (seconds, 0.01-60; default the server's, 10 s) is the command watchdog: a session that
        sends nothing for that long is ended by the server (the robot holds its last commanded
        configuration), so a client that pauses longer must raise it. `take_over` takes the
        command lease of an exclusive robot from the session holding it."""
        from ._teleop import Teleop

        start = pb.SessionStart(
            robot=robot,
            world=world,
            seed=[] if seed is None else [float(x) for x in seed],
            take_over=take_over,
        )
        if session_timeout is not None:
            start.session_timeout = float(session_timeout)
        o = _options(**options)
        if o is not None:
            start.options.CopyFrom(o)
        return Teleop(self, start)
