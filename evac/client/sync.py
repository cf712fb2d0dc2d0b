"""The blocking device client: the asyncio client run on a private event loop in a background thread."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Coroutine
from typing import Any, TypeVar

import numpy as np

from evac.client.answers import Answer
from evac.client.client import AsyncClient, ClientConfig, Stream, StreamCounts
from evac.core.camera import Camera
from evac.core.conventions import Convention

T = TypeVar("T")


class Client:
    """One device's connection to the server, with blocking calls (``with Client(config) as client``)."""

    def __init__(self, config: ClientConfig) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="evac-client", daemon=True)
        self.thread.start()
        self.inner: AsyncClient = self.call(self.make_client(config))

    @staticmethod
    async def make_client(config: ClientConfig) -> AsyncClient:
        """The asyncio client, made on the private loop."""
        return AsyncClient(config)

    def call(self, coroutine: Coroutine[Any, Any, T]) -> T:
        """Run a coroutine on the private loop and wait for its result."""
        return asyncio.run_coroutine_threadsafe(coroutine, self.loop).result()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection and stop the loop."""
        self.call(self.inner.aclose())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join()
        self.loop.close()

    @property
    def id(self) -> str | None:
        """The device id (None before registration)."""
        return self.inner.id

    def register(self) -> str:
        """Register (again); the device id."""
        return self.call(self.inner.register())

    def send_frame(self, image: bytes, camera: Camera, *, timestamp: float, device_pose: np.ndarray | None = None,
                   convention: Convention = Convention.OPENCV) -> Answer:
        """POST one camera frame; its typed answer."""
        return self.call(self.inner.send_frame(image, camera, timestamp=timestamp, device_pose=device_pose,
                                               convention=convention))

    def send_pose(self, pose: np.ndarray, *, timestamp: float, frame: str = "floorplan",
                  convention: Convention = Convention.OPENCV) -> Answer:
        """POST one pose tracked on the device; its typed answer."""
        return self.call(self.inner.send_pose(pose, timestamp=timestamp, frame=frame, convention=convention))

    def stream(self) -> SyncStream:
        """The WebSocket stream (``with client.stream() as stream``)."""
        return SyncStream(self)


class SyncStream:
    """Blocking face of :class:`evac.client.client.Stream`."""

    def __init__(self, client: Client) -> None:
        self.client = client
        self.inner: Stream = client.inner.stream()

    def __enter__(self) -> SyncStream:
        self.client.call(self.inner.__aenter__())
        return self

    def __exit__(self, *_) -> None:
        self.client.call(self.inner.close())

    @property
    def counts(self) -> StreamCounts:
        """Sent, skipped, lost messages and reconnects."""
        return self.inner.counts

    def send_frame(self, image: bytes, camera: Camera, *, timestamp: float, device_pose: np.ndarray | None = None,
                   convention: Convention = Convention.OPENCV) -> int | None:
        """Send one frame; its ``seq`` (None when not sent)."""
        return self.client.call(self.inner.send_frame(image, camera, timestamp=timestamp, device_pose=device_pose,
                                                      convention=convention))

    def send_pose(self, pose: np.ndarray, *, timestamp: float, frame: str = "floorplan",
                  convention: Convention = Convention.OPENCV) -> int | None:
        """Send one pose; its ``seq`` (None when not sent)."""
        return self.client.call(self.inner.send_pose(pose, timestamp=timestamp, frame=frame, convention=convention))

    def next_answer(self, timeout_s: float = 10.0) -> Answer | None:
        """The next answer, or None after ``timeout_s``."""
        return self.client.call(self.inner.next_answer(timeout_s))
