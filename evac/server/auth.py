"""Who may call what: the enrolment and operator keys, device tokens, and the scope checks.

Three kinds of bearer credentials (``Authorization: Bearer <secret>``; the WebSocket also takes
``?token=``):

- the **enrolment key** may only ``POST /v1/clients`` (enrol a device, which gets a device token);
- a **device token** may report for its own device only: frames, poses, the stream and routes;
- the **operator key** reads operator data (``/v1/state``, ``/v1/density``, the dashboard's data)
  and takes operator actions.

Missing or unknown credentials answer 401, valid ones of the wrong scope 403. Both keys live in
``keys.json`` (``{"enrolment": ..., "operator": ...}``, mode 0600) in the server's state folder,
written on first start unless ``--keys FILE`` supplies them. An operator endpoint declares
``dependencies=[Depends(app.state.require_operator)]`` (see :func:`evac.server.app.create_app`).
"""

from __future__ import annotations

import hashlib
import hmac
import os
from pathlib import Path
from typing import TYPE_CHECKING

from evac.core.keys import KEYS_FILE, Keys, read_keys, write_keys
from evac.server.errors import Forbidden, Unauthorized

if TYPE_CHECKING:
    from evac.server.registry import Client, Registry

def default_state_dir() -> Path:
    """``$XDG_STATE_HOME/evac``, else ``~/.local/state/evac``."""
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return base / "evac"


def server_keys(state_dir: Path | None, keys_file: Path | None) -> Keys:
    """The keys a server runs with: ``keys_file``; else ``state_dir/keys.json``, written on first start;
    fresh in-memory keys when neither is given (a server in a test)."""
    if keys_file is not None:
        return read_keys(keys_file)
    if state_dir is None:
        return Keys.generate()
    path = Path(state_dir) / KEYS_FILE
    if path.exists():
        return read_keys(path)
    keys = Keys.generate()
    write_keys(path, keys)
    return keys


def bearer_secret(authorization: str | None) -> str:
    """The secret of an ``Authorization: Bearer <secret>`` header value; Unauthorized when there is none."""
    scheme, _, secret = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not secret.strip():
        raise Unauthorized("missing bearer credentials: send 'Authorization: Bearer <token or key>'")
    return secret.strip()


def token_digest(token: str) -> str:
    """What the server stores of a device token (SHA-256, hex): a copied state folder holds no usable token."""
    return hashlib.sha256(token.encode()).hexdigest()


class Guard:
    """The scope checks of one server: the keys, and the registry that knows the device tokens."""

    def __init__(self, keys: Keys, registry: Registry) -> None:
        self.keys, self.registry = keys, registry

    def enrolment(self, authorization: str | None) -> None:
        """Pass the enrolment key; 403 for the operator key or a device token, 401 for anything else."""
        self._key_only(authorization, self.keys.enrolment, forbidden="only the enrolment key may enrol devices",
                       unknown="unknown enrolment key: POST /v1/clients needs 'Authorization: Bearer <enrolment key>'")

    def operator(self, authorization: str | None) -> None:
        """Pass the operator key; 403 for a device token or the enrolment key, 401 for anything else."""
        self._key_only(authorization, self.keys.operator,
                       forbidden="operator data needs the operator key, not a device token or the enrolment key",
                       unknown="unknown operator key: send 'Authorization: Bearer <operator key>'")

    def _key_only(self, authorization: str | None, key: str, *, forbidden: str, unknown: str) -> None:
        secret = bearer_secret(authorization)
        if hmac.compare_digest(secret.encode(), key.encode()):
            return
        if self.keys.is_enrolment(secret) or self.keys.is_operator(secret) or self.registry.device_of(secret) is not None:
            raise Forbidden(forbidden)
        raise Unauthorized(unknown)

    def device(self, authorization: str | None) -> Client:
        """The device of a device token; 403 for the server's keys (they are no device), 401 otherwise."""
        secret = bearer_secret(authorization)
        if self.keys.is_enrolment(secret) or self.keys.is_operator(secret):
            raise Forbidden("device endpoints need a device token: enrol with POST /v1/clients first")
        return self.registry.authenticate(authorization)

    def device_or_operator(self, authorization: str | None) -> None:
        """Pass a device token or the operator key (routes from any position)."""
        secret = bearer_secret(authorization)
        if not self.keys.is_operator(secret):
            self.device(authorization)
