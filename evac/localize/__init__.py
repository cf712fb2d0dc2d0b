"""Online localizer: frame (+ intrinsics) -> pose on the floorplan; per-device trackers; device-frame alignment.

    from evac.localize import Localizer, Tracker, DeviceFrameAlignment
    localizer = Localizer("MAPDIR")                  # loads the map bundle once (picklable: reloads by path)
    result = localizer.localize(image, camera)       # LocalizationResult: success, pose, x, y, heading, ...
    tracker = Tracker(localizer); tracker.track(image, camera)   # one per device stream
    tracker.track(image, camera, device_pose=pose)   # a device that tracks itself: fused with its odometry
    alignment = DeviceFrameAlignment(); alignment.add(device_pose, result.pose); alignment.to_floor(device_pose)
"""

from evac.core.errors import AlignmentError
from evac.localize.alignment import DeviceAlignmentConfig, DeviceFrameAlignment, fit_alignment
from evac.localize.errors import LocalizeError
from evac.localize.evaluate import LocalizationReport, evaluate
from evac.localize.fusion import DriftModel, PoseFilter
from evac.localize.localizer import LocalizationResult, Localizer, LocalizerConfig
from evac.localize.tracker import Tracker, TrackerConfig, TrackingState

__all__ = ["AlignmentError", "DeviceAlignmentConfig", "DeviceFrameAlignment", "DriftModel", "LocalizationReport",
           "LocalizationResult", "LocalizeError", "Localizer", "LocalizerConfig", "PoseFilter", "Tracker",
           "TrackerConfig", "TrackingState", "evaluate", "fit_alignment"]
