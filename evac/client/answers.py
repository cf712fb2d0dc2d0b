"""The server's answers as typed records (fields as docs/protocol.md and the OpenAPI schema describe them)."""

from __future__ import annotations

from dataclasses import dataclass

from evac.core.protocol import AnswerType


@dataclass(frozen=True, kw_only=True)
class PoseEstimate:
    """A camera-to-floorplan pose.

    Attributes:
        position: [x, y, z] metres, floorplan frame (z up).
        orientation: unit quaternion [qx, qy, qz, qw] of the camera's OpenCV axes.
        heading_deg: viewing direction on the floor, degrees counter-clockwise from +x.
    """

    position: tuple[float, ...]
    orientation: tuple[float, ...]
    heading_deg: float


@dataclass(frozen=True, kw_only=True)
class Route:
    """The best route to an exit from the latest congestion-aware field.

    Attributes:
        exit: the exit's name.
        waypoints: [x, y] metres from the device's position to the exit.
        eta_s: expected walking time, seconds.
        instructions: the route in words.
        gates: the region-network borders it walks through first, in order (empty or not sent: none).
    """

    exit: str
    waypoints: tuple[tuple[float, float], ...]
    eta_s: float
    instructions: tuple[str, ...]
    gates: tuple[int, ...] = ()


@dataclass(frozen=True, kw_only=True)
class Alignment:
    """The device's own frame -> floorplan frame.

    Attributes:
        rotation: quaternion [qx, qy, qz, qw] acting on device positions in the project's axes.
        translation: [x, y, z] metres.
        scale: 1 for metric tracking.
        convention: the pose convention of the device poses it was fitted on.
        matrix: 4x4 rows: floorplan position = matrix @ [device position in the convention's axes, 1].
        residual_m: RMS position residual of its inlier pairs, metres.
        pairs: inlier frame pairs.
        age_s: seconds since the fit, when the answer was sent.
    """

    rotation: tuple[float, ...]
    translation: tuple[float, ...]
    scale: float
    convention: str
    matrix: tuple[tuple[float, ...], ...]
    residual_m: float
    pairs: int
    age_s: float


@dataclass(frozen=True, kw_only=True)
class Reply:
    """The answer to a frame or a pose.

    Attributes:
        seq: the message's sequence number (None over HTTP).
        success: False when the frame could not be localized (no pose is guessed).
        pose: this frame's pose (None when not localized).
        confidence: the localizer's confidence in [0, 1]; None for a pose report.
        position_std_m: standard deviation of the camera centre, metres (None when unknown).
        odometry: the pose is the device's own odometry from its last visual fix (None for a pose report or
            from older servers).
        frame_ts: device timestamp of the frame or pose answered.
        route: from the device's latest known position (None before the first, or off the walkable floor).
        alignment: the device frame's alignment (None before the first fit).
        density_version: the density map the route was planned on.
        latency_s: seconds from sending to this answer, measured by the client.
    """

    seq: int | None = None
    success: bool
    pose: PoseEstimate | None
    confidence: float | None
    position_std_m: float | None
    frame_ts: float
    route: Route | None
    alignment: Alignment | None
    density_version: int
    latency_s: float | None = None
    odometry: bool | None = None


@dataclass(frozen=True, kw_only=True)
class Notice:
    """An answer that is not a reply.

    Attributes:
        seq: the message's sequence number (None over HTTP).
        detail: the server's explanation.
        latency_s: seconds from sending to this answer, measured by the client.
    """

    seq: int | None = None
    detail: str
    latency_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class Dropped(Notice):
    """A frame superseded by a newer one before a worker took it (the latest frame wins); ``frame_ts`` is its
    timestamp."""

    frame_ts: float | None


@dataclass(frozen=True, kw_only=True)
class Throttled(Notice):
    """The localization workers are overloaded: send no frame for ``retry_after_s`` seconds."""

    retry_after_s: float


@dataclass(frozen=True, kw_only=True)
class Refused(Notice):
    """A message the server refused (``status`` as over HTTP: 401, 409, 413, 422, ...)."""

    status: int


Answer = Reply | Dropped | Throttled | Refused


def reply_from(data: dict, *, seq: int | None, latency_s: float | None) -> Reply:
    """A :class:`Reply` from its JSON/msgpack map."""
    pose, route, alignment = data.get("pose"), data.get("route"), data.get("alignment")
    return Reply(
        seq=seq, success=bool(data["success"]), frame_ts=float(data["frame_ts"]),
        pose=None if pose is None else PoseEstimate(position=tuple(pose["position"]),
                                                    orientation=tuple(pose["orientation"]),
                                                    heading_deg=float(pose["heading_deg"])),
        confidence=data.get("confidence"), position_std_m=data.get("position_std_m"), odometry=data.get("odometry"),
        route=None if route is None else Route(exit=route["exit"], eta_s=float(route["eta_s"]),
                                               waypoints=tuple(tuple(p) for p in route["waypoints"]),
                                               instructions=tuple(route["instructions"]),
                                               gates=tuple(route.get("gates", ()))),
        alignment=None if alignment is None else Alignment(
            rotation=tuple(alignment["rotation"]), translation=tuple(alignment["translation"]),
            scale=float(alignment["scale"]), convention=alignment["convention"],
            matrix=tuple(tuple(row) for row in alignment["matrix"]), residual_m=float(alignment["residual_m"]),
            pairs=int(alignment["pairs"]), age_s=float(alignment["age_s"])),
        density_version=int(data["density_version"]), latency_s=latency_s)


def answer_from(data: dict, *, latency_s: float | None = None) -> Answer:
    """The typed answer of one stream message (``type`` picks the record)."""
    kind, seq = data.get("type", AnswerType.REPLY.value), data.get("seq")
    if kind == AnswerType.REPLY.value:
        return reply_from(data, seq=seq, latency_s=latency_s)
    if kind == AnswerType.DROPPED.value:
        return Dropped(seq=seq, frame_ts=data.get("frame_ts"), detail=str(data.get("detail", "")), latency_s=latency_s)
    if kind == AnswerType.THROTTLE.value:
        return Throttled(seq=seq, retry_after_s=float(data.get("retry_after_s", 1.0)),
                         detail=str(data.get("detail", "")), latency_s=latency_s)
    return Refused(seq=seq, status=int(data.get("status", 0)), detail=str(data.get("detail", "")),
                   latency_s=latency_s)
