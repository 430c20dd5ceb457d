"""Typed errors: every failed call raises a FlareError subclass named after the gRPC status code,
carrying the server's message, the code and the method that failed."""
import grpc


class FlareError(Exception):
    """A call to a flare service failed. .code is the grpc.StatusCode, .details the server's message."""

    def __init__(self, method, code, details):
        self.method, self.code, self.details = method, code, details
        super().__init__(f"{method}: {code.name}: {details}")


class InvalidArgument(FlareError):
    """The request was malformed (bad task list, trials < 1, an action out of range, ...)."""


class NotFound(FlareError):
    """An unknown task, adapter, session or evaluation."""


class AlreadyExists(FlareError):
    """An evaluation id reused with a different request."""


class FailedPrecondition(FlareError):
    """The request cannot run in this state (e.g. a method that needs an MLLM arbiter)."""


class ResourceExhausted(FlareError):
    """A server limit (sessions, message size) was reached."""


class Unavailable(FlareError):
    """The service (or one it depends on) cannot be reached."""


class DeadlineExceeded(FlareError):
    """The call did not finish within its deadline."""


class Unauthenticated(FlareError):
    """Missing or wrong credentials."""


_BY_CODE = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.ALREADY_EXISTS: AlreadyExists,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPrecondition,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.DEADLINE_EXCEEDED: DeadlineExceeded,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
}


def from_rpc_error(method, err):
    """The typed error for a grpc.RpcError raised by `method`."""
    code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    details = err.details() if hasattr(err, "details") else str(err)
    return _BY_CODE.get(code, FlareError)(method, code, details or "")
