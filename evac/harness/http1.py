"""A lean HTTP/1.1 keep-alive client for the replay's pose requests.

One connection per simulated device, requests one after another on it, bodies built once: a load
generator whose own CPU per request is a fraction of the server's (httpx spent 4.5 ms of the
replay's CPU per pose, against the server's 1.7 ms, so the replay rather than the server set the pace).
Responses need a ``Content-Length`` (the evac server always sends one).
"""

from __future__ import annotations

import asyncio
import ssl as ssl_module
from dataclasses import dataclass
from urllib.parse import urlsplit

from evac.core.errors import EvacError

HEADER_LIMIT_BYTES = 64 * 1024
"""Largest response head read."""


class HttpError(EvacError):
    """A connection that failed or a response that is not HTTP/1.1."""


@dataclass(frozen=True)
class Answer:
    """One response: status, headers (lower-case names) and body."""

    status: int
    headers: dict[str, str]
    body: bytes


class Http1Connection:
    """A persistent connection to one server, opened on first use and reopened after a failure."""

    def __init__(self, base_url: str, *, ssl_context: ssl_module.SSLContext | None = None) -> None:
        parts = urlsplit(base_url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise HttpError(f"not an http(s) URL: {base_url!r}")
        self.host, self.secure = parts.hostname, parts.scheme == "https"
        self.port = parts.port or (443 if self.secure else 80)
        self.ssl_context = ssl_context if ssl_context is not None else (
            ssl_module.create_default_context() if self.secure else None)
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    async def request(self, method: str, path: str, *, headers: dict[str, str], body: bytes = b"",
                      timeout_s: float = 10.0) -> Answer:
        """Send one request and read its response; HttpError (connection closed) on any failure or timeout."""
        try:
            return await asyncio.wait_for(self._exchange(method, path, headers, body), timeout_s)
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError) as err:
            self.close()
            raise HttpError(f"{type(err).__name__}: {err}") from None
        except asyncio.TimeoutError:
            self.close()
            raise HttpError(f"no response within {timeout_s} s") from None

    async def connect(self, *, timeout_s: float = 30.0) -> None:
        """Open the connection now (else the first request does); HttpError when it cannot be opened."""
        try:
            await asyncio.wait_for(self._open(), timeout_s)
        except (OSError, asyncio.TimeoutError) as err:
            self.close()
            raise HttpError(f"cannot connect to {self.host}:{self.port}: {type(err).__name__} {err}") from None

    async def _open(self) -> None:
        if self._writer is None:
            self._reader, self._writer = await asyncio.open_connection(
                self.host, self.port, ssl=self.ssl_context, limit=HEADER_LIMIT_BYTES)

    async def _exchange(self, method: str, path: str, headers: dict[str, str], body: bytes) -> Answer:
        await self._open()
        head = [f"{method} {path} HTTP/1.1", f"Host: {self.host}:{self.port}", f"Content-Length: {len(body)}",
                *(f"{name}: {value}" for name, value in headers.items())]
        self._writer.write(("\r\n".join(head) + "\r\n\r\n").encode("latin-1") + body)
        await self._writer.drain()
        status_line, *lines = (await self._reader.readuntil(b"\r\n\r\n")).decode("latin-1").split("\r\n")
        version, status, _ = (status_line + " ").split(" ", 2)
        if not version.startswith("HTTP/1."):
            raise ValueError(f"not an HTTP/1.x status line: {status_line[:80]!r}")
        fields = {}
        for line in lines:
            name, sep, value = line.partition(":")
            if sep:
                fields[name.strip().lower()] = value.strip()
        content = await self._reader.readexactly(int(fields.get("content-length", "0")))
        if fields.get("connection", "").lower() == "close":
            self.close()
        return Answer(status=int(status), headers=fields, body=content)

    def close(self) -> None:
        """Drop the connection (the next request opens a new one)."""
        if self._writer is not None:
            self._writer.close()
        self._reader = self._writer = None

