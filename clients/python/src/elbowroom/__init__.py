"""Python client of the elbowroom gRPC service.

    from elbowroom import Client, Pose

    with Client("127.0.0.1:50051") as c:
        pose = c.fk("iiwa14", [0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.0]).pose
        for s in c.ik("iiwa14", pose, alpha=0.0):
            print(s.branch, s.q)

Units are SI (metres, radians, seconds); poses are `base_from_flange` in the robot's base frame,
worlds are in the world frame. Outcomes (`OK`, `UNREACHABLE`, ...) are answers, not exceptions;
refused requests raise `ElbowroomError`, which names the offending field. The generated messages
and stubs are `elbowroom.v1.elbowroom_pb2` and `elbowroom.v1.elbowroom_pb2_grpc`.
"""

from ._errors import ElbowroomError
from ._pose import Pose
from ._world import ball, capsule, cuboid, cylinder, half_space, plane, plane_through
from ._client import Client, FkResult, IkSolution, Solution, Waypoint
from ._teleop import Teleop, TeleopReply

__all__ = [
    "Client",
    "ElbowroomError",
    "FkResult",
    "IkSolution",
    "Pose",
    "Solution",
    "Teleop",
    "TeleopReply",
    "Waypoint",
    "ball",
    "capsule",
    "cuboid",
    "cylinder",
    "half_space",
    "plane",
    "plane_through",
]
