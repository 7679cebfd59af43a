"""Refused requests as exceptions that name the field."""

import grpc


class ElbowroomError(Exception):
    """A request the service refused (or could not answer).

    `code` is the gRPC status code (`grpc.StatusCode`); for `INVALID_ARGUMENT`, `field` is the
    offending field as the service names it (e.g. `base_from_flange.rotation`) and `reason` what
    is wrong with it; otherwise `field` is None and `reason` is the service's message.
    """

    def __init__(self, code, message):
        self.code = code
        self.message = message
        self.field = None
        self.reason = message
        if code == grpc.StatusCode.INVALID_ARGUMENT and ": " in message:
            self.field, self.reason = message.split(": ", 1)
        super().__init__(f"{code.name}: {message}")

    @classmethod
    def from_rpc(cls, e):
        return cls(e.code(), e.details() or "")


def call(fn, *args, **kwargs):
    """Runs a stub call, turning `grpc.RpcError` into `ElbowroomError`."""
    try:
        return fn(*args, **kwargs)
    except grpc.RpcError as e:
        raise ElbowroomError.from_rpc(e) from None
