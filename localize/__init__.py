"""Online localizer: frame (+ intrinsics) -> pose on the floorplan; per-device trackers; device-frame alignment."""
