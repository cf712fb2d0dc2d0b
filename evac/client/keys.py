"""The enrolment key a device registers with, read from the operator's ``keys.json``."""

from __future__ import annotations

import json
from pathlib import Path

from evac.client.client import ClientError


def enrolment_key(path: Path) -> str:
    """The ``enrolment`` entry of a keys file ``{"enrolment": "...", "operator": "..."}``; ClientError when the
    file cannot be read or has none."""
    try:
        keys = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise ClientError(f"cannot read the keys file {path}: {err}") from None
    key = keys.get("enrolment") if isinstance(keys, dict) else None
    if not isinstance(key, str) or not key:
        raise ClientError(f"the keys file {path} has no 'enrolment' key")
    return key
