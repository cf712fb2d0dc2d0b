"""Request and reply models of the HTTP API (they document it in OpenAPI at /docs)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from evac.server.poses import MAX_COORDINATE_M, QUATERNION_NORM_TOLERANCE

Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
"""A world coordinate (m), bounded by :data:`evac.server.poses.MAX_COORDINATE_M`."""


class ClientCreate(BaseModel):
    """Registration of a device."""

    name: str | None = Field(None, max_length=100, description="a label shown on the dashboard")


class ClientCreated(BaseModel):
    """A registered device: send ``Authorization: Bearer <token>`` from now on."""

    id: str
    token: str


ConventionName = Literal["opencv", "unity", "arkit", "arcore", "openxr"]
CONVENTION_HELP = ("axes of the reported pose: opencv (the project's: world z up, camera x right, y down, z "
                   "forward), unity (y up, left-handed, camera looks +z), arkit/arcore/openxr (y up, "
                   "right-handed, camera looks -z); converted by the server")


class PoseIn(BaseModel):
    """A camera-to-world pose tracked on the device, in the axes of its ``convention``."""

    model_config = ConfigDict(allow_inf_nan=False)

    timestamp: float = Field(description="device time of the pose, seconds")
    position: list[Coordinate] = Field(description="[x, y, z] metres", min_length=3, max_length=3)
    orientation: list[Annotated[float, Field(ge=-1 - QUATERNION_NORM_TOLERANCE, le=1 + QUATERNION_NORM_TOLERANCE)]] = Field(
        description="unit quaternion [qx, qy, qz, qw] (norm within 0.05 of 1)", min_length=4, max_length=4)
    frame: Literal["floorplan", "device"] = Field("floorplan", description="floorplan frame, or the device's own "
                                                  "frame once its frames have been localized")
    convention: ConventionName = Field("opencv", description=CONVENTION_HELP)


class PoseOut(BaseModel):
    """A camera-to-floorplan pose."""

    position: list[float]
    orientation: list[float]
    heading_deg: float = Field(description="viewing direction on the floor, degrees counter-clockwise from +x")


class RouteOut(BaseModel):
    """The best route to an exit from the latest cost-to-go field."""

    exit: str
    waypoints: list[list[float]]
    eta_s: float
    instructions: list[str]
    gates: list[int] = Field(default_factory=list, description="borders of the floor's region network (link "
                             "indices) the route walks through first, in order; empty for the exit's shortest way")


class AlignmentOut(BaseModel):
    """The device's own frame -> floorplan frame, fitted on its localized frames' device poses."""

    rotation: list[float] = Field(description="unit quaternion [qx, qy, qz, qw], acting on device positions in the "
                                  "project's axes")
    translation: list[float] = Field(description="[x, y, z] metres, floorplan frame")
    scale: float = Field(description="1 for metric AR tracking")
    convention: ConventionName = Field(description="the convention of the device poses it was fitted on")
    matrix: list[list[float]] = Field(description="4x4 row-major: floorplan position = matrix @ [device position "
                                      "in the convention's own axes, 1]")
    residual_m: float = Field(description="RMS position residual of the fit's inlier pairs, metres")
    pairs: int = Field(description="inlier frame pairs of the fit")
    age_s: float = Field(description="seconds since the fit")


class Reply(BaseModel):
    """Answer to a frame or a pose."""

    success: bool = Field(description="False when the frame could not be localized (no pose is guessed)")
    pose: PoseOut | None
    confidence: float | None = Field(description="the localizer's confidence in [0, 1] (0 when not localized); "
                                     "null for a pose report")
    position_std_m: float | None = Field(description="first-order standard deviation of the camera centre, metres; "
                                         "null when not localized or for a pose report")
    odometry: bool | None = Field(default=None, description="true when the frame's pose is the device's own "
                                  "odometry (its device_pose) from its last visual fix, for a view the map does not "
                                  "cover; null for a pose report")
    frame_ts: float = Field(description="the timestamp of the frame or pose this answer refers to")
    route: RouteOut | None = Field(description="from the client's latest known position; null before the first "
                                   "or when it is off the walkable floor")
    alignment: AlignmentOut | None = Field(description="for a device that sends its own poses with its frames; "
                                           "null before the first fit")
    density_version: int


class RouteReply(BaseModel):
    """Answer to ``GET /v1/route``."""

    route: RouteOut
    density_version: int


class ErrorOut(BaseModel):
    """A refused request."""

    detail: str = Field(description="what was wrong, for a person to read")


def error_responses(*statuses: int) -> dict[int, dict]:
    """OpenAPI ``responses`` entries of the given error statuses (the JSON body is :class:`ErrorOut`)."""
    return {status: {"model": ErrorOut, "description": ERROR_MEANINGS[status]} for status in statuses}


ERROR_MEANINGS = {
    400: "bad image (empty, corrupt, not JPEG/PNG)",
    401: "missing or unknown bearer credentials",
    403: "valid credentials of the wrong scope (device token, enrolment key, operator key)",
    404: "this server has no map bundle: it takes no frames",
    409: "a device-frame pose before the device's frame is aligned",
    413: "image above the size limit",
    422: "a value that is missing, non-finite or out of range, or a position off the walkable floor",
    429: "this client sends faster than its share: retry after Retry-After seconds",
    503: "the server is overloaded: retry after Retry-After seconds",
}
"""What each error status of the API means (documented on every endpoint that can answer it)."""
