"""The device protocol's wire format, shared by the server and the clients (docs/protocol.md describes it).

HTTP: ``POST /v1/clients`` (register), ``POST /v1/frames`` (multipart), ``POST /v1/poses`` (JSON).
WebSocket ``/v1/stream``: one binary msgpack map per message each way; every answer carries the
``seq`` of the message it answers and a ``type`` (:class:`AnswerType`).
"""

from __future__ import annotations

import enum

import msgpack

from evac.core.errors import EvacError

CLIENTS_PATH = "/v1/clients"
FRAMES_PATH = "/v1/frames"
POSES_PATH = "/v1/poses"
STREAM_PATH = "/v1/stream"
POLICY_VIOLATION = 1008
"""WebSocket close code of a refused handshake (no or unknown token)."""


class ProtocolError(EvacError):
    """Bytes that are not one msgpack map."""


class MessageType(enum.Enum):
    """What a device sends over the stream."""

    FRAME = "frame"
    POSE = "pose"


class AnswerType(enum.Enum):
    """What the server answers over the stream."""

    REPLY = "reply"
    DROPPED = "dropped"
    THROTTLE = "throttle"
    ERROR = "error"


def pack(message: dict) -> bytes:
    """One msgpack message (binary fields as msgpack bin)."""
    return msgpack.packb(message, use_bin_type=True)


def unpack(data: bytes | None) -> dict:
    """One msgpack message as a map; ProtocolError when it is not one."""
    if data is None:
        raise ProtocolError("send binary msgpack messages, not text")
    try:
        message = msgpack.unpackb(data, raw=False)
    except (ValueError, msgpack.UnpackException) as err:
        raise ProtocolError(f"not a msgpack message: {err}") from None
    if not isinstance(message, dict):
        raise ProtocolError("a message must be a msgpack map")
    return message


def form_fields(message: dict) -> dict[str, str]:
    """A frame message's fields (all but ``image``) as the multipart form of ``POST /v1/frames``
    (lists comma-separated)."""
    return {key: ",".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)
            for key, value in message.items() if key not in ("image", "type", "seq") and value is not None}
