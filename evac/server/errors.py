"""Errors a request can cause, each with the HTTP status the API answers it with."""

from __future__ import annotations

from evac.core.errors import EvacError


class RequestError(EvacError):
    """A request the server refuses; ``status`` is its HTTP status code."""

    status = 400
    headers: dict[str, str] = {}


class BadImage(RequestError):
    """The uploaded image is empty, corrupt or not JPEG/PNG."""

    status = 400


class ImageTooLarge(RequestError):
    """The uploaded image is above the size limit."""

    status = 413


class InvalidInput(RequestError):
    """Intrinsics or a pose that are missing, non-finite or meaningless."""

    status = 422


class Unauthorized(RequestError):
    """No bearer token, or one the server did not issue."""

    status = 401
    headers = {"WWW-Authenticate": "Bearer"}


class NotAligned(RequestError):
    """A device-frame pose from a device whose frame is not yet aligned to the floorplan."""

    status = 409


class OutOfMap(RequestError):
    """A position in a wall or off the floorplan, too far from walkable floor to route from."""

    status = 422


class NoMap(RequestError):
    """Frames sent to a server started without a map bundle."""

    status = 501


class Overloaded(RequestError):
    """The localization workers' queues are full; the client should retry later."""

    status = 503

    def __init__(self, message: str, *, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s
        self.headers = {"Retry-After": str(retry_after_s)}


class BadHazard(RequestError):
    """A hazard that cannot be placed: unknown exit, bad polygon."""

    status = 422


class NoExitWouldRemain(RequestError):
    """A hazard that would close every exit."""

    status = 409


class NotFound(RequestError):
    """A hazard id that is not in force."""

    status = 404
