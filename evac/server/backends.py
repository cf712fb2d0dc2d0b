"""The frame backend of a map bundle: one :class:`localize.Localizer` per worker, a tracker per device."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evac.core.camera import Camera
from evac.localize.localizer import LOCALIZER_CONFS, Localizer, LocalizerConfig
from evac.localize.tracker import Tracker, TrackingState
from evac.server.localization import Localized, Prior

MAX_TRACKING_GAP_S = 1.0
"""A device silent for longer than this is relocalized from scratch (its motion model is stale)."""


def recent(earlier: float | None, timestamp: float) -> bool:
    """Whether a frame at ``earlier`` can seed the motion model of one at ``timestamp``."""
    return earlier is not None and 0.0 <= timestamp - earlier <= MAX_TRACKING_GAP_S


def prior_motion(prior: Prior, device_pose: np.ndarray | None) -> np.ndarray | None:
    """Camera motion from the prior's frame to this one, from the device's own poses of both (None when
    either is missing): ``inv(D_now) @ D_prior``."""
    if prior.device_pose is None or device_pose is None:
        return None
    return np.linalg.inv(device_pose) @ prior.device_pose


@dataclass
class MapLocalizer:
    """Localizes frames against one map bundle, tracking each device between its frames.

    A frame is tracked from the newer of two motion models: this worker's memory of the device (its
    tracker, which also keeps the last frame's matches) or the prior the frame carries (so a frame of a
    device whose previous frame another worker served is tracked too). With neither, it is relocalized.

    Attributes:
        localizer: the map's single-image localizer (loaded once per worker process).
        trackers: per-client trackers.
        last_timestamp: per-client timestamp of the previous frame this worker served.
    """

    localizer: Localizer
    trackers: dict[str, Tracker] = field(default_factory=dict)
    last_timestamp: dict[str, float] = field(default_factory=dict)

    def localize(self, image: np.ndarray, camera: Camera, *, client_id: str, timestamp: float,
                 device_pose: np.ndarray | None = None, prior: Prior | None = None) -> Localized:
        """Track the client's next frame (relocalizing when lost, after a gap, or with no motion model; with the
        device's own pose, placing it by the device's odometry when the map cannot)."""
        tracker = self.trackers.setdefault(client_id, Tracker(localizer=self.localizer))
        previous = self.last_timestamp.get(client_id)
        remembered = tracker.state is TrackingState.OK and recent(previous, timestamp)
        carried = prior is not None and recent(prior.timestamp, timestamp)
        if carried and not (remembered and previous >= prior.timestamp):
            tracker.start_from(prior.pose, motion=prior_motion(prior, device_pose))
        elif not remembered:
            tracker.reset()
        self.last_timestamp[client_id] = timestamp
        result = tracker.track(image, camera, dt_s=None if previous is None else timestamp - previous,
                               device_pose=device_pose)
        if not result.success:
            return Localized(success=False, inliers=int(result.inliers))
        return Localized(success=True, pose=result.pose, inliers=int(result.inliers),
                         confidence=float(result.confidence), odometry=result.odometry,
                         position_std_m=float(result.position_std_m) if np.isfinite(result.position_std_m) else None)

    def forget(self, client_id: str) -> None:
        """Drop an expired client's tracker."""
        self.trackers.pop(client_id, None)
        self.last_timestamp.pop(client_id, None)


def map_localizer(map_dir: str, config: LocalizerConfig | None = None) -> MapLocalizer:
    """Worker-side factory: load the bundle at ``map_dir`` once, with ``config`` (None: the default preset)."""
    config = config if config is not None else LOCALIZER_CONFS["default"]
    return MapLocalizer(localizer=Localizer(map_dir, config=config))
