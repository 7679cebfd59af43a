"""A Python gRPC client against a running `elbowroom serve`.

Usage: python test_client.py HOST:PORT STUB_DIR

STUB_DIR holds stubs generated from proto/ with grpcio-tools:
    python -m grpc_tools.protoc -I proto --python_out=STUB_DIR --grpc_python_out=STUB_DIR \
        proto/elbowroom/v1/elbowroom.proto

Lists robots, solves IK, plans a path and runs a short teleoperation stream (with one bad
command, which must get an error outcome while the stream goes on). Exits non-zero on failure.
"""

import math
import queue
import sys


def main() -> int:
    addr, stub_dir = sys.argv[1], sys.argv[2]
    sys.path.insert(0, stub_dir)
    import grpc
    from elbowroom.v1 import elbowroom_pb2 as pb
    from elbowroom.v1 import elbowroom_pb2_grpc as rpc

    channel = grpc.insecure_channel(addr)
    grpc.channel_ready_future(channel).result(timeout=10)

    # Robots.
    robots = rpc.RobotsStub(channel).ListRobots(pb.ListRobotsRequest(), timeout=10)
    names = [r.name for r in robots.robots]
    assert "paper" in names, names
    print(f"robots: {names}")

    # FK -> IK round trip.
    q = [0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3]
    kin = rpc.KinematicsStub(channel)
    fk = kin.ForwardKinematics(
        pb.ForwardKinematicsRequest(robot="paper", configurations=[pb.Joints(q=q)]),
        timeout=10,
    ).results[0]
    ik = kin.InverseKinematics(
        pb.InverseKinematicsRequest(
            robot="paper", base_from_flange=fk.base_from_flange, alpha=fk.alpha
        ),
        timeout=10,
    )
    assert ik.reachable and len(ik.solutions) == 8, ik
    own = next(s for s in ik.solutions if s.branch == fk.branch)
    err = max(abs(math.remainder(a - b, 2 * math.pi)) for a, b in zip(own.q, q))
    assert err < 1e-9, (own.q, q)
    print(f"ik: 8 branches, round-trip error {err:.1e} rad")

    # A malformed request is INVALID_ARGUMENT naming the field.
    bad = pb.Pose()
    bad.CopyFrom(fk.base_from_flange)
    bad.rotation.w += 1e-3
    try:
        kin.InverseKinematics(
            pb.InverseKinematicsRequest(robot="paper", base_from_flange=bad), timeout=10
        )
        raise AssertionError("an off-unit quaternion must be refused")
    except grpc.RpcError as e:
        assert e.code() == grpc.StatusCode.INVALID_ARGUMENT, e
        assert e.details().startswith("base_from_flange.rotation"), e.details()

    # Plan a short straight path.
    def shifted(pose, dx):
        p = pb.Pose()
        p.CopyFrom(pose)
        p.translation.x += dx
        return p

    points = [
        pb.PathPoint(base_from_flange=shifted(fk.base_from_flange, 0.002 * i), dt=0.02)
        for i in range(10)
    ]
    plan = rpc.RedundancyStub(channel).PlanPath(
        pb.PlanPathRequest(robot="paper", waypoints=points, start=q, samples=90),
        timeout=60,
    )
    assert len(plan.waypoints) == 10
    ok = sum(w.outcome == pb.OUTCOME_OK for w in plan.waypoints)
    assert ok == 10, [pb.Outcome.Name(w.outcome) for w in plan.waypoints]
    print(f"plan: {ok}/10 waypoints ok on branch {plan.branch}")

    # Teleoperate: start, 5 commands (the third malformed), replies in order.
    outbox: "queue.Queue[pb.TeleopRequest | None]" = queue.Queue()

    def requests():
        while True:
            m = outbox.get()
            if m is None:
                return
            yield m

    outbox.put(pb.TeleopRequest(start=pb.SessionStart(robot="paper", seed=q)))
    replies = rpc.TeleopStub(channel).Teleoperate(requests(), timeout=60)
    for seq in range(1, 6):
        dt = float("nan") if seq == 3 else 0.01
        outbox.put(
            pb.TeleopRequest(
                command=pb.TeleopCommand(
                    seq=seq,
                    base_from_flange=shifted(fk.base_from_flange, 0.001 * seq),
                    dt=dt,
                )
            )
        )
    got = []
    for r in replies:
        assert r.WhichOneof("msg") == "solution", r
        got.append(r.solution)
        if len(got) == 5:
            break
    outbox.put(None)
    assert [s.seq for s in got] == [1, 2, 3, 4, 5], [s.seq for s in got]
    outcomes = [pb.Outcome.Name(s.solution.outcome) for s in got]
    assert outcomes[2] == "OUTCOME_INVALID_COMMAND", outcomes
    assert got[2].error.startswith("command.dt"), got[2].error
    assert all(o == "OUTCOME_OK" for i, o in enumerate(outcomes) if i != 2), outcomes
    print(f"teleop: {outcomes}")
    channel.close()
    print("python client: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
