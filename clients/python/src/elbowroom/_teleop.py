"""A Teleoperate session: one bidirectional stream, one reply per command, in order."""

import collections
import queue
import threading

import grpc

from ._client import Solution
from ._errors import ElbowroomError
from ._pose import Pose, vec3
from .v1 import elbowroom_pb2 as pb

_END = object()


class TeleopReply:
    """The answer to one command: `seq`, `solution` (a `Solution`), `pose` (the target that was
    resolved, after twist integration; None for a malformed command) and `error` (what was
    wrong with a malformed command, naming the field; empty otherwise)."""

    def __init__(self, m):
        self.seq = m.seq
        self.solution = Solution(m.solution)
        self.pose = Pose.from_pb(m.base_from_flange) if m.HasField("base_from_flange") else None
        self.error = m.error

    def __repr__(self):
        return f"TeleopReply(seq={self.seq}, {self.solution!r}, error={self.error!r})"


class Teleop:
    """A session opened by `Client.teleop`. A background thread reads replies, so commands may
    be pipelined: `send` returns at once, `recv` returns replies in order, `command` does both
    for one command. Use as a context manager (closing ends the stream and frees the session);
    a stream the server ends raises `ElbowroomError` from `recv`."""

    def __init__(self, client, start):
        self._closed = False
        self._outbox = queue.Queue()
        self._outbox.put(pb.TeleopRequest(start=start))
        self._inbox = queue.Queue()
        self._backlog = collections.deque()
        self._seq = 0
        self._timeout = client.timeout
        # The robot in a header too, so that a proxy can route every stream of one robot to
        # the same server (the message itself is not visible to it).
        metadata = tuple(client.metadata) + (("elbowroom-robot", start.robot),)
        self._call = client.teleop_stub.Teleoperate(self._requests(), metadata=metadata)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _requests(self):
        while True:
            m = self._outbox.get()
            if m is None:
                return
            yield m

    def _read(self):
        try:
            for r in self._call:
                self._inbox.put(r)
        except Exception as e:  # grpc.RpcError when the stream ends with a status
            err = ElbowroomError.from_rpc(e) if hasattr(e, "code") else e
            # A proxy resets a stream whose server went away (HAProxy: RST_STREAM CANCEL), which
            # gRPC reports as CANCELLED; this client cancels nothing itself, so it is the
            # server being unavailable, and the caller should reconnect.
            if isinstance(err, ElbowroomError) and err.code == grpc.StatusCode.CANCELLED and not self._closed:
                err = ElbowroomError(
                    grpc.StatusCode.UNAVAILABLE,
                    f"the stream was reset from the server's side (it or the proxy went away; {err.message}); reconnect",
                )
            self._inbox.put(err)
        finally:
            self._inbox.put(_END)

    def _next(self, timeout):
        m = self._inbox.get(timeout=timeout or self._timeout)
        if m is _END:
            self._inbox.put(_END)
            raise EOFError("the session has ended")
        if isinstance(m, Exception):
            self._inbox.put(_END)
            raise m
        return m

    def send(self, pose=None, dt=0.01, twist=None, preferred_alpha=None):
        """Sends one command: an absolute flange `pose` (base frame), or a `twist` =
        (linear m/s, angular rad/s), both base frame, integrated over `dt` seconds. Returns its
        sequence number."""
        self._seq += 1
        cmd = pb.TeleopCommand(seq=self._seq, dt=dt)
        if pose is not None:
            cmd.base_from_flange.CopyFrom(pose.to_pb())
        elif twist is not None:
            linear, angular = twist
            cmd.twist.CopyFrom(pb.Twist(linear=vec3(linear), angular=vec3(angular)))
        else:
            raise ValueError("give a pose or a twist")
        if preferred_alpha is not None:
            cmd.preferred_alpha = preferred_alpha
        self._outbox.put(pb.TeleopRequest(command=cmd))
        return self._seq

    def recv(self, timeout=None):
        """The next command's reply (a `TeleopReply`), waiting at most `timeout` seconds."""
        if self._backlog:
            return self._backlog.popleft()
        while True:
            m = self._next(timeout)
            if m.WhichOneof("msg") == "solution":
                return TeleopReply(m.solution)

    def command(self, pose=None, dt=0.01, twist=None, preferred_alpha=None, timeout=None):
        """Sends one command and waits for its reply; replies to earlier commands that were not
        read yet stay for `recv`."""
        seq = self.send(pose, dt, twist, preferred_alpha)
        skipped = []
        while True:
            r = self.recv(timeout)
            if r.seq == seq:
                self._backlog.extendleft(reversed(skipped))
                return r
            skipped.append(r)

    def update_world(self, add=(), planes=None, clear=False, timeout=None):
        """Changes the session's world (see `Client.update_world`); returns the new version.
        Raises `ElbowroomError` when the update is refused. Replies to commands sent before it
        stay for `recv`."""
        u = pb.UpdateWorldRequest(add_obstacles=list(add), clear_obstacles=clear)
        if planes is not None:
            u.replace_planes = True
            u.planes.extend(planes)
        self._outbox.put(pb.TeleopRequest(world_update=u))
        while True:
            m = self._next(timeout)
            if m.WhichOneof("msg") == "world_applied":
                a = m.world_applied
                if a.error:
                    raise ElbowroomError(grpc.StatusCode.INVALID_ARGUMENT, a.error)
                return a.version
            self._backlog.append(TeleopReply(m.solution))

    def close(self):
        """Ends the stream (the server frees the session)."""
        self._closed = True
        self._outbox.put(None)
        self._reader.join(timeout=5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
