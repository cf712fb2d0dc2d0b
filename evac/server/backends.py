"""The frame backend of a map bundle: one :class:`localize.Localizer` per worker, a tracker per device."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evac.core.camera import Camera
from evac.localize.localizer import LOCALIZER_CONFS, Localizer, LocalizerConfig
from evac.localize.tracker import Tracker
from evac.server.localization import Localized

MAX_TRACKING_GAP_S = 1.0
"""A device silent for longer than this is relocalized from scratch (its motion model is stale)."""


@dataclass
class MapLocalizer:
    """Localizes frames against one map bundle, tracking each device between its frames.

    Attributes:
        localizer: the map's single-image localizer (loaded once per worker process).
        trackers: per-client trackers.
        last_timestamp: per-client timestamp of the previous frame.
    """

    localizer: Localizer
    trackers: dict[str, Tracker] = field(default_factory=dict)
    last_timestamp: dict[str, float] = field(default_factory=dict)

    def localize(self, image: np.ndarray, camera: Camera, *, client_id: str, timestamp: float) -> Localized:
        """Track the client's next frame (relocalizing when lost or after a gap)."""
        tracker = self.trackers.setdefault(client_id, Tracker(localizer=self.localizer))
        previous = self.last_timestamp.get(client_id)
        if previous is not None and not 0.0 <= timestamp - previous <= MAX_TRACKING_GAP_S:
            tracker.reset()
        self.last_timestamp[client_id] = timestamp
        result = tracker.track(image, camera)
        if not result.success:
            return Localized(success=False, inliers=int(result.inliers))
        return Localized(success=True, pose=result.pose, inliers=int(result.inliers),
                         confidence=float(result.confidence),
                         position_std_m=float(result.position_std_m) if np.isfinite(result.position_std_m) else None)

    def forget(self, client_id: str) -> None:
        """Drop an expired client's tracker."""
        self.trackers.pop(client_id, None)
        self.last_timestamp.pop(client_id, None)


def map_localizer(map_dir: str, config: LocalizerConfig | None = None) -> MapLocalizer:
    """Worker-side factory: load the bundle at ``map_dir`` once, with ``config`` (None: the default preset)."""
    config = config if config is not None else LOCALIZER_CONFS["default"]
    return MapLocalizer(localizer=Localizer(map_dir, config=config))
