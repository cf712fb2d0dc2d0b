"""The server's persistent state: enrolled devices, their token validity and device-frame alignments, in SQLite.

One file, ``DIR/state.sqlite3`` under the server's ``--state DIR`` (an in-memory database without
one). A restart with the same folder keeps every device served: its token still authenticates and
its device frame is still aligned. Tokens are stored as SHA-256 digests only. Writes happen at
enrolment and at most once per ``alignment_interval_s`` per device (alignment refits); WAL mode keeps
readers and the writer apart.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evac.core.errors import EvacError

DATABASE_FILE = "state.sqlite3"
"""Name of the database in the state folder."""
SCHEMA = """
CREATE TABLE IF NOT EXISTS devices (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    token_sha256 TEXT NOT NULL UNIQUE,
    enrolled_at REAL NOT NULL,
    expires_at REAL NOT NULL,
    device_poses BLOB,
    floor_poses BLOB,
    convention TEXT NOT NULL DEFAULT 'opencv',
    fitted_at REAL
);
"""


class StateError(EvacError):
    """The state database cannot be opened or is not this server's."""


@dataclass(frozen=True, kw_only=True)
class DeviceRecord:
    """One enrolled device as stored.

    Attributes:
        id: public identifier.
        name: label given at enrolment.
        token_sha256: digest of its bearer token.
        expires_at: wall-clock time (Unix s) after which the token no longer authenticates.
        device_poses: (n, 4, 4) device poses of the alignment's pose pairs (n = 0 before any).
        floor_poses: (n, 4, 4) localized floorplan poses of the same frames.
        convention: the pose convention of its device poses (``evac.core.conventions.Convention`` value).
        fitted_at: wall-clock time (Unix s) of the alignment's latest fit, None before the first.
    """

    id: str
    name: str
    token_sha256: str
    expires_at: float
    device_poses: np.ndarray
    floor_poses: np.ndarray
    convention: str = "opencv"
    fitted_at: float | None = None


def _blob(poses: np.ndarray) -> bytes:
    return np.ascontiguousarray(poses, dtype="<f8").tobytes()


def _poses(blob: bytes | None) -> np.ndarray:
    return np.zeros((0, 4, 4)) if not blob else np.frombuffer(blob, dtype="<f8").reshape(-1, 4, 4).copy()


class DeviceStore:
    """Enrolled devices in SQLite (thread-safe: alignment refits write from worker threads)."""

    def __init__(self, state_dir: Path | None = None) -> None:
        """Open (creating) ``state_dir/state.sqlite3``; an in-memory database when ``state_dir`` is None."""
        target = ":memory:"
        if state_dir is not None:
            Path(state_dir).mkdir(parents=True, exist_ok=True)
            target = str(Path(state_dir) / DATABASE_FILE)
        try:
            self._db = sqlite3.connect(target, check_same_thread=False, isolation_level=None)
            if state_dir is not None:
                self._db.execute("PRAGMA journal_mode=WAL")
            self._db.executescript(SCHEMA)
        except sqlite3.DatabaseError as err:
            raise StateError(f"cannot open the state database {target}: {err}") from None
        self._lock = threading.Lock()

    def add(self, *, id: str, name: str, token_sha256: str, expires_at: float) -> None:
        """Store a newly enrolled device."""
        with self._lock:
            self._db.execute("INSERT INTO devices (id, name, token_sha256, enrolled_at, expires_at) VALUES (?,?,?,?,?)",
                             (id, name, token_sha256, time.time(), expires_at))

    def find(self, token_sha256: str) -> DeviceRecord | None:
        """The device whose token has this digest, None when there is none or its token has expired."""
        with self._lock:
            row = self._db.execute("SELECT id, name, token_sha256, expires_at, device_poses, floor_poses, convention, "
                                   "fitted_at FROM devices "
                                   "WHERE token_sha256 = ? AND expires_at > ?", (token_sha256, time.time())).fetchone()
        if row is None:
            return None
        return DeviceRecord(id=row[0], name=row[1], token_sha256=row[2], expires_at=row[3],
                            device_poses=_poses(row[4]), floor_poses=_poses(row[5]), convention=row[6], fitted_at=row[7])

    def save_alignment(self, device_id: str, device_poses: np.ndarray, floor_poses: np.ndarray, *, convention: str,
                       fitted_at: float | None) -> None:
        """Replace a device's alignment: pose pairs, their convention, the time of the latest fit (Unix s)."""
        with self._lock:
            self._db.execute("UPDATE devices SET device_poses = ?, floor_poses = ?, convention = ?, fitted_at = ? "
                             "WHERE id = ?", (_blob(device_poses), _blob(floor_poses), convention, fitted_at,
                                              device_id))

    def purge_expired(self) -> int:
        """Delete the devices whose tokens have expired; how many."""
        with self._lock:
            return self._db.execute("DELETE FROM devices WHERE expires_at <= ?", (time.time(),)).rowcount

    def count(self) -> int:
        """Devices stored (expired ones included until purged)."""
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM devices").fetchone()[0]

    def close(self) -> None:
        """Close the database."""
        with self._lock:
            self._db.close()
