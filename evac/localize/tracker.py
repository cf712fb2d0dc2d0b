"""Per-device tracking of an image stream (ORB-SLAM2 ``Tracking::Track`` without mapping).

Each frame: constant-velocity prediction -> the previous frame's map points projected into a search
window -> refinement -> local-map tracking (points of the keyframes that see the tracked points and of
their covisible keyframes) -> refinement. A lost (or, if blurred, weakly tracked) frame is tracked again
from its dense features and with a looser chi-square test. When that fails, or before the first
fix, the frame is relocalized from scratch by the :class:`Localizer`.

A device that tracks itself (visual-inertial odometry) can pass its own pose of each frame: its motion
since the last frame then replaces the constant-velocity prediction, and a frame neither tracking nor
relocalization places (a view the mapping walk never saw, e.g. turning on the spot towards an unmapped
wall) is placed by that odometry from the last visual fix, for a few seconds and metres. Each visual fix is
fused with the odometry's prediction (:class:`evac.localize.fusion.PoseFilter`): where the view constrains the
pose poorly, the device's motion holds it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from evac.core.camera import Camera
from evac.localize.fusion import DriftModel, PoseFilter
from evac.localize.localizer import (LocalizationResult, Localizer, PoseHypothesis, Stage, extend_by_projection,
                                refine_with_matches)
from evac.localize.matching import Matches, ProjectionConfig, QueryFrame, match_by_projection, viewing_keyframes
from evac.localize.pose import CHI2_2DOF_95, PnPConfig, pose_difference, spatial_support
from evac.localize.timing import StageTimer
from evac.mapping.features import Features


class TrackingState(Enum):
    """Where a tracker stands."""

    NOT_INITIALIZED = "not_initialized"
    OK = "ok"
    LOST = "lost"


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    """Tracking thresholds (ORB-SLAM2 monocular values where it has them).

    Attributes:
        motion: projection of the previous frame's points around the predicted pose.
        motion_wide: the retry with a doubled window when too few matched.
        min_motion_matches: below this, retry with the wide window.
        local_map: projection of the local map's points around the tracked pose.
        local_keyframes: keyframes seeing the tracked points that seed the local map.
        covisible: covisible keyframes added per seed keyframe.
        nearby: keyframes seeing most of the pose's view added too (the area the camera turns towards
            may share no points with the keyframes seen so far).
        fallback: projection of those keyframes' points around the prediction when too few of the last
            frame's points match.
        min_inliers: inliers needed to keep tracking.
        min_inliers_after_fix: inliers needed on the frame right after a (re)localization.
        min_tight_inliers_dense: a dense (blurred) frame tracked with fewer inliers under the tight
            chi-square test is tracked again with ``blurred_refinement`` (few tight inliers on a
            smeared frame drift: 0.25-0.45 m, 2-6 deg over a 31-46 px head turn).
        blurred_refinement: that looser refinement: twice the chi-square threshold (sigma x 1.4; on
            the blurred walks 1.000 / 1.000 of the frames within 0.25 m / 2 deg, 0.993 / 1.000 with
            the relocalizer's 4 x).
        max_step_m: largest camera displacement from the predicted pose accepted as tracking.
        max_turn_deg: largest rotation away from the predicted pose accepted as tracking.
        verify_step_m: a tracked pose this far (m) from the last frame's is checked against relocalization:
            the relocalized pose replaces it, and without one it must pass the relocalizer's inlier, support
            and uncertainty gates. A motion model predicts little across such a step (a low frame rate or a
            fast move): at 1 frame/s on the real TUM office frames (0.1-0.4 m per frame), tracking accepted
            poses 0.29-0.97 m and 6-24 deg off on 30-44 inliers where relocalization found 249-375 and < 1 cm.
            Walking at 1.4 m/s, a 5 Hz stream (0.28 m per frame, the demo's headsets) stays below.
        verify_turn_deg: the same for a rotation (deg) since the last frame (a head turn of 240 deg/s at 30
            frames/s stays below; at 5 Hz, 50 deg/s).
        verify_gap_s: the same for a frame that comes this long (s) after the last one (below 4 frames/s; on
            the TUM frames a pose tracked 1 s after the last moved 0.13 m but was 0.29 m / 5.8 deg off).
        verify_inlier_share: the same for a pose tracked on fewer than this share of the last frame's inliers,
            except that the relocalized pose replaces it only on more inliers (after a fast head turn the
            browser client's frames were tracked 0.28-0.52 m off on 34-56 inliers for seven frames, where
            relocalization found 375-403 and < 5 cm).
        odometry_s: a lost frame of a device that reports its own poses is placed by them from the last visual
            fix while that fix is at most this old (s) ...
        odometry_m: ... and the device has moved at most this far (m) since it (visual-inertial odometry drifts
            about 1 % of the distance walked: a few centimetres).
        odometry_gate_m: while the odometry can place a frame, a visual pose further than this (m) from where it
            places it is refused (a look-alike place: relocalization on a hall's repeated bays put frames 11 m off,
            and tracking held on to it) ...
        odometry_gate_deg: ... or turned more than this (deg) from it.
        drift: the odometry's drift, by which a visual fix is weighed against it.
    """

    motion: ProjectionConfig = field(default_factory=lambda: ProjectionConfig(window_px=15.0, ratio=0.8,
                                                                                  max_distance=50))
    motion_wide: ProjectionConfig = field(default_factory=lambda: ProjectionConfig(window_px=30.0, ratio=0.8, max_distance=50,
                                                                                       neighbours=32))
    fallback: ProjectionConfig = field(default_factory=lambda: ProjectionConfig(window_px=10.0))
    min_motion_matches: int = 20
    local_map: ProjectionConfig = field(default_factory=lambda: ProjectionConfig(window_px=4.0, neighbours=6))
    local_keyframes: int = 5
    covisible: int = 5
    nearby: int = 5
    min_inliers: int = 30
    min_inliers_after_fix: int = 50
    min_tight_inliers_dense: int = 60
    blurred_refinement: PnPConfig = field(default_factory=lambda: PnPConfig(chi2_threshold=2.0 * CHI2_2DOF_95))
    max_step_m: float = 0.5
    max_turn_deg: float = 20.0
    verify_step_m: float = 0.3
    verify_turn_deg: float = 10.0
    verify_gap_s: float = 0.25
    verify_inlier_share: float = 0.25
    odometry_s: float = 5.0
    odometry_m: float = 3.0
    odometry_gate_m: float = 0.5
    odometry_gate_deg: float = 5.0
    drift: DriftModel = field(default_factory=DriftModel)


@dataclass
class Tracker:
    """Keeps one device's state between frames.

    Attributes:
        localizer: the shared single-image localizer (its map is used for tracking).
        config: thresholds.
        state: tracking state.
        cam_from_world: the last tracked world-to-camera pose.
        velocity: last frame-to-frame motion (``T_cw(t) @ inv(T_cw(t-1))``); None right after a
            (re)localization, when the motion is unknown and the wide window is searched.
        tracked: map points matched in the last frame.
        tracked_descriptors: (len(tracked), 32) the last frame's descriptors of those matches.
        device_pose: the device's own camera-to-device-world pose of the last frame (None when it sent none).
        fused: the pose fused from the visual fixes and the device's odometry since the first of them (None:
            no fix to place frames from by odometry).
        since_fix_s: time since the last visual fix (s).
        since_fix_m: the device's path length since that fix (m).
    """

    localizer: Localizer
    config: TrackerConfig = field(default_factory=TrackerConfig)
    state: TrackingState = TrackingState.NOT_INITIALIZED
    cam_from_world: np.ndarray | None = None
    velocity: np.ndarray | None = None
    tracked: Matches = field(default_factory=Matches.empty)
    tracked_descriptors: np.ndarray = field(default_factory=lambda: np.zeros((0, 32), np.uint8))
    device_pose: np.ndarray | None = None
    fused: PoseFilter | None = None
    since_fix_s: float = 0.0
    since_fix_m: float = 0.0

    def reset(self) -> None:
        """Forget the device's motion (e.g. after a long gap)."""
        self.state, self.cam_from_world, self.velocity = TrackingState.NOT_INITIALIZED, None, None
        self.forget_matches()
        self.forget_odometry()

    def start_from(self, world_from_cam: np.ndarray, *, motion: np.ndarray | None = None) -> None:
        """Track on from a pose known elsewhere (a prior carried by the request) instead of this
        tracker's memory: the next frame is predicted at ``motion @ inv(world_from_cam)``.

        Arguments:
            world_from_cam: camera-to-world pose of an earlier frame of the device.
            motion: camera motion from that frame to the next one (``T_cw(next) @ inv(T_cw(earlier))``,
                e.g. from the device's own poses); None when unknown: the wide window is searched around
                the earlier pose and the stricter inlier count of a fresh fix applies.
        """
        self.state, self.cam_from_world, self.velocity = TrackingState.OK, np.linalg.inv(world_from_cam), motion
        self.forget_matches()
        self.forget_odometry()  # the pose may itself have come from odometry: no fix to chain it from

    def forget_matches(self) -> None:
        """Drop the last frame's matches."""
        self.tracked, self.tracked_descriptors = Matches.empty(), np.zeros((0, 32), np.uint8)

    def forget_odometry(self) -> None:
        """Drop the device's last pose and the fix its odometry places frames from."""
        self.device_pose, self.fused = None, None

    def track(self, image: np.ndarray, camera: Camera, *, dt_s: float | None = None,
              device_pose: np.ndarray | None = None) -> LocalizationResult:
        """Localize the next frame of the stream.

        Arguments:
            image: grey or BGR uint8 image of the camera's size.
            camera: its intrinsics.
            dt_s: time since the previous frame (s), when known: after ``verify_gap_s`` a tracked pose is
                checked against relocalization.
            device_pose: the device's own camera-to-device-world pose of the frame (OpenCV axes), when it
                tracks itself.

        Returns:
            The frame's result (``success`` False when neither tracking, relocalization nor odometry placed it).
        """
        timer = StageTimer()
        motion = self.follow_device(device_pose, dt_s)
        odometry = self.odometry_pose(motion, dt_s)
        if motion is not None and self.state is TrackingState.OK:  # the filter's prediction when it has one
            self.velocity = motion if odometry is None else np.linalg.inv(odometry) @ np.linalg.inv(self.cam_from_world)
        result = self.track_query(self.localizer.query_frame(image, camera, timer=timer), timer=timer, image=image,
                                  dt_s=dt_s)
        if result.success and odometry is not None and not self.agrees(result.pose, odometry):
            result = replace(result, success=False, pose=None, stage=Stage.GATES)
        if result.success and device_pose is not None:
            result = self.fuse(result)
            self.since_fix_s = self.since_fix_m = 0.0
        elif result.success:
            self.fused = None
        elif odometry is not None:
            result = self.placed_by_odometry(result, odometry)
        return result

    def fuse(self, result: LocalizationResult) -> LocalizationResult:
        """A visual fix fused with the odometry's prediction (or starting the filter); tracking goes on from
        the fused pose."""
        if self.fused is None or result.information is None:
            self.fused = None if result.information is None else PoseFilter.from_fix(
                result.pose, result.information, drift=self.config.drift)
            return result
        pose = self.fused.fuse(result.pose, result.information)
        self.cam_from_world = np.linalg.inv(pose)
        return replace(result, pose=pose, position_std_m=self.fused.position_std_m)

    def follow_device(self, device_pose: np.ndarray | None, dt_s: float | None) -> np.ndarray | None:
        """Keep the frame's device pose and add its motion to the odometry since the fix; returns the camera
        motion since the last frame (``T_cw(t) @ inv(T_cw(t-1))``), None without both device poses."""
        previous, self.device_pose = self.device_pose, device_pose
        if previous is None or device_pose is None:
            self.fused = None
            return None
        self.since_fix_s += dt_s or 0.0
        self.since_fix_m += float(np.linalg.norm(device_pose[:3, 3] - previous[:3, 3]))
        return np.linalg.inv(device_pose) @ previous

    def odometry_pose(self, motion: np.ndarray | None, dt_s: float | None) -> np.ndarray | None:
        """Where the device's ``motion`` since the last frame carries the fused pose (camera-to-world); None
        (and the filter dropped) without a fix within ``odometry_s`` and ``odometry_m``."""
        config = self.config
        if (self.fused is None or motion is None or self.since_fix_s > config.odometry_s
                or self.since_fix_m > config.odometry_m):
            self.fused = None
            return None
        return self.fused.predict(np.linalg.inv(motion), dt_s=dt_s or 0.0).copy()

    def agrees(self, pose: np.ndarray, odometry: np.ndarray) -> bool:
        """Whether a visual pose lies within ``odometry_gate_m`` / ``odometry_gate_deg`` of the odometry's."""
        step, turn = pose_difference(np.linalg.inv(pose), np.linalg.inv(odometry))
        return bool(step <= self.config.odometry_gate_m and turn <= self.config.odometry_gate_deg)

    def placed_by_odometry(self, lost: LocalizationResult, pose: np.ndarray) -> LocalizationResult:
        """A lost (or refused) frame placed at the odometry's ``pose``; tracking goes on from there."""
        self.state, self.cam_from_world, self.velocity = TrackingState.OK, np.linalg.inv(pose), None
        self.forget_matches()
        return replace(lost, success=True, pose=pose, inliers=0, confidence=0.0, odometry=True)

    def track_features(self, features: Features, camera: Camera) -> LocalizationResult:
        """Localize the next frame from ORB features already extracted (undistorted pixels): as
        :meth:`track`, without the dense-feature retries that need the image."""
        timer = StageTimer()
        return self.track_query(QueryFrame.from_features(features, camera, self.localizer.world), timer=timer)

    def track_query(self, frame: QueryFrame, *, timer: StageTimer, image: np.ndarray | None = None,
                    dt_s: float | None = None) -> LocalizationResult:
        """Track a query frame, relocalizing when tracking loses it; ``image`` enables the dense retries; a
        tracked pose after a large motion or a ``dt_s`` gap is checked against relocalization."""
        result, dense = None, None
        if self.state is TrackingState.OK:
            if image is None:
                result = self.track_frame(frame, pnp=self.localizer.config.pnp, timer=timer)
            else:
                result, dense = self.track_blurred(image, frame, timer=timer)
        tracked = result is not None
        moved = tracked and (self.largepose_difference(result) or (dt_s is not None and dt_s > self.config.verify_gap_s))
        if moved or (tracked and self.inliers_dropped(result)):
            result, frame, tracked = self.verified(result, frame, dense, timer=timer, image=image,
                                                   outvote=not moved)
        elif tracked:
            frame = dense or frame
        elif image is None:
            result = self.localizer.relocalize(frame, timer=timer)
        else:
            result, frame = self.localizer.relocalize_image(image, frame, timer=timer, dense=dense)
        self.update(result, frame, tracked=tracked)
        return result

    def track_blurred(self, image: np.ndarray, frame: QueryFrame, *, timer: StageTimer
                      ) -> tuple[LocalizationResult | None, QueryFrame | None]:
        """Track a frame; when that fails (motion blur), again from its dense features, then with the
        looser ``blurred_refinement`` (tried last: its inliers bias the rotation of frames the tight
        test tracks).

        Returns:
            The result (None when lost) and the dense frame when one was extracted.
        """
        localizer = self.localizer
        result = self.track_frame(frame, pnp=localizer.config.pnp, timer=timer)
        if result is not None and (not frame.dense or result.inliers >= self.config.min_tight_inliers_dense):
            return result, None
        dense = localizer.denser_frame(image, frame, timer=timer)
        blurred = dense or frame
        if dense is not None:
            result = self.track_frame(dense, pnp=localizer.config.pnp, timer=timer)
        if blurred.dense and (result is None or result.inliers < self.config.min_tight_inliers_dense):
            result = self.track_frame(blurred, pnp=self.config.blurred_refinement, timer=timer) or result
        return result, dense

    def track_frame(self, frame: QueryFrame, *, pnp: PnPConfig, timer: StageTimer) -> LocalizationResult | None:
        """Motion-model and local-map tracking; None when the frame is lost.

        The motion model's search uses the last frame's points (and descriptors); when too few of them
        match, the points of the keyframes nearest to the predicted pose are searched instead.

        Arguments:
            pnp: refinement settings.
        """
        world, config = self.localizer.world, self.config
        known_motion = self.velocity is not None
        predicted = self.velocity @ self.cam_from_world if known_motion else self.cam_from_world
        previous, descriptors = self.tracked.points, self.tracked_descriptors
        with timer.stage("motion"):
            matches = match_by_projection(frame, world, previous, predicted, descriptors=descriptors,
                                          config=config.motion if known_motion else config.motion_wide)
            if known_motion and len(matches) < config.min_motion_matches:
                matches = match_by_projection(frame, world, previous, predicted, descriptors=descriptors,
                                              config=config.motion_wide)
            if len(matches) < config.min_motion_matches:  # the view turned away from the last points
                matches = match_by_projection(frame, world, world.local_points(self.nearby_map(frame, predicted)),
                                              predicted, config=config.fallback)
        if len(matches) < config.min_motion_matches:
            return None
        with timer.stage("refine"):
            pose, matches = refine_with_matches(frame, world, predicted, matches, config=pnp)
        if len(matches) < config.min_motion_matches // 2:
            return None
        seeds, _ = world.observing_keyframes(matches.points)
        seeds = seeds[:config.local_keyframes]
        local = np.unique(np.concatenate([seeds, self.nearby_map(frame, pose)]
                                         + [world.best_covisible(k, count=config.covisible) for k in seeds]))
        with timer.stage("local_map"):
            pose, matches = extend_by_projection(frame, world, pose, matches, local, projection=config.local_map,
                                                 pnp=pnp)
        needed = config.min_inliers if known_motion else config.min_inliers_after_fix
        if len(matches) < needed or not self.plausible_step(predicted, pose):
            return None  # tracked poses are gated by the motion model, not by the relocalizer's uncertainty cap
        hypothesis = self.localizer.assess(frame, PoseHypothesis(cam_from_world=pose, matches=matches,
                                                                 keyframe=int(seeds[0])), timer=timer)
        return self.localizer.result(hypothesis, timer=timer)

    def largepose_difference(self, result: LocalizationResult) -> bool:
        """Whether a tracked pose moved more than ``verify_step_m`` / ``verify_turn_deg`` since the last frame."""
        step, turn = pose_difference(np.linalg.inv(result.pose), self.cam_from_world)
        return step > self.config.verify_step_m or turn > self.config.verify_turn_deg

    def inliers_dropped(self, result: LocalizationResult) -> bool:
        """Whether a tracked pose rests on fewer than ``verify_inlier_share`` of the last frame's inliers."""
        return result.inliers < self.config.verify_inlier_share * len(self.tracked)

    def verified(self, result: LocalizationResult, frame: QueryFrame, dense: QueryFrame | None, *,
                 timer: StageTimer, image: np.ndarray | None, outvote: bool = False
                 ) -> tuple[LocalizationResult, QueryFrame, bool]:
        """A tracked pose after a large motion (or on few inliers), checked against relocalization.

        Arguments:
            frame, dense: the image's frame and its dense frame (when tracking extracted one, then tracked on it).
            outvote: the relocalized pose replaces the tracked one only on more inliers (a pose tracked on few
                inliers; on a blurred frame relocalization can be no better supported and further off).

        Returns:
            (result, its frame, whether it is the tracked one): the relocalized pose when there is one; else the
            tracked pose if it passes the relocalizer's gates (inliers, spatial support, uncertainty); else a failure.
        """
        localizer = self.localizer
        if image is None:
            checked, checked_frame = localizer.relocalize(frame, timer=timer), frame
        else:
            checked, checked_frame = localizer.relocalize_image(image, frame, timer=timer, dense=dense)
        if checked.success and (not outvote or checked.inliers > result.inliers):
            return checked, checked_frame, False
        frame = dense or frame
        hypothesis = PoseHypothesis(cam_from_world=np.linalg.inv(result.pose), matches=result.matches,
                                    keyframe=result.keyframe if result.keyframe is not None else -1,
                                    position_std_m=result.position_std_m,
                                    spread=spatial_support(frame.features.xy[result.matches.features], frame.camera))
        if localizer.acceptable(hypothesis, frame):
            return result, frame, True
        return LocalizationResult(success=False, timings_ms=dict(timer.stages)), frame, False

    def nearby_map(self, frame: QueryFrame, cam_from_world: np.ndarray) -> np.ndarray:
        """The keyframes that see most of a pose's view, and their best covisible keyframes."""
        world, config = self.localizer.world, self.config
        viewing = viewing_keyframes(world, cam_from_world, frame.camera, count=config.nearby)
        return np.unique(np.concatenate([viewing] + [world.best_covisible(k, count=config.covisible) for k in viewing]))

    def plausible_step(self, predicted: np.ndarray, cam_from_world: np.ndarray) -> bool:
        """Whether a tracked pose stays within a frame's plausible motion of the prediction."""
        step, turn = pose_difference(cam_from_world, predicted)
        return bool(step <= self.config.max_step_m and turn <= self.config.max_turn_deg)

    def update(self, result: LocalizationResult, frame: QueryFrame, *, tracked: bool) -> None:
        """Advance the motion model with a frame's result (``tracked``: found by tracking, not relocalized)."""
        if not result.success:
            self.state, self.velocity = TrackingState.LOST, None
            self.forget_matches()
            return
        cam_from_world = np.linalg.inv(result.pose)
        self.velocity = cam_from_world @ np.linalg.inv(self.cam_from_world) if tracked else None
        self.state, self.cam_from_world, self.tracked = TrackingState.OK, cam_from_world, result.matches
        self.tracked_descriptors = frame.features.descriptors[result.matches.features]
