"""The server's two secrets, ``keys.json`` (``{"enrolment": ..., "operator": ...}``, mode 0600), and the
bearer header every project client sends them in (see :mod:`evac.server.auth` for who may call what)."""

from __future__ import annotations

import hmac
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from evac.core.errors import EvacError

KEYS_FILE = "keys.json"
"""Name of the keys file in the state folder."""
KEY_BYTES = 32
"""Entropy of a generated key (bytes, URL-safe base64 encoded)."""


class KeysError(EvacError):
    """A keys file that cannot be read or written, or lacks a key."""


@dataclass(frozen=True, kw_only=True)
class Keys:
    """The server's two secrets.

    Attributes:
        enrolment: lets a device enrol (``POST /v1/clients``).
        operator: reads operator data and takes operator actions.
    """

    enrolment: str
    operator: str

    @classmethod
    def generate(cls) -> Keys:
        """Two fresh random keys."""
        return cls(enrolment=secrets.token_urlsafe(KEY_BYTES), operator=secrets.token_urlsafe(KEY_BYTES))

    def is_enrolment(self, secret: str) -> bool:
        """Whether ``secret`` is the enrolment key (constant time)."""
        return hmac.compare_digest(secret.encode(), self.enrolment.encode())

    def is_operator(self, secret: str) -> bool:
        """Whether ``secret`` is the operator key (constant time)."""
        return hmac.compare_digest(secret.encode(), self.operator.encode())


def read_keys(path: str | Path) -> Keys:
    """The keys of a ``keys.json``; KeysError naming what is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as err:
        raise KeysError(f"cannot read the keys file {path}: {err.strerror}") from None
    except json.JSONDecodeError as err:
        raise KeysError(f"{path}: not JSON ({err.msg} at line {err.lineno})") from None
    if not isinstance(data, dict):
        raise KeysError(f"{path}: expected an object with 'enrolment' and 'operator' keys")
    for name in ("enrolment", "operator"):
        if not isinstance(data.get(name), str) or len(data[name]) < 16:
            raise KeysError(f"{path}: '{name}' must be a string of at least 16 characters")
    if data["enrolment"] == data["operator"]:
        raise KeysError(f"{path}: the enrolment and operator keys must differ")
    return Keys(enrolment=data["enrolment"], operator=data["operator"])


def write_keys(path: str | Path, keys: Keys) -> Path:
    """Write ``keys`` to ``path``, readable by the owner only (mode 0600, set before any byte is written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w") as out:
        os.fchmod(out.fileno(), 0o600)
        json.dump({"enrolment": keys.enrolment, "operator": keys.operator}, out, indent=2)
        out.write("\n")
    return path


def bearer_headers(secret: str) -> dict[str, str]:
    """The request headers carrying ``secret`` (for the project's own clients)."""
    return {"Authorization": f"Bearer {secret}"}
