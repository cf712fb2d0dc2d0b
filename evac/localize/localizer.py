"""Single-image localization against a map bundle (ORB-SLAM2 ``Tracking::Relocalization``).

    localizer = Localizer("MAPDIR")
    result = localizer.localize(image, camera)          # or prior=camera_to_world 4x4
    if result.success: result.pose, result.x, result.y, result.heading

Pipeline: ORB features -> BoW vector -> relocalization candidates (inverted index, covisibility
groups) -> per candidate: BoW-guided matching -> PnP RANSAC -> motion-only refinement -> more matches
by projecting the map points of the candidate and its covisible keyframes -> refinement -> accepted
at >= ``min_inliers`` inliers; otherwise ``success`` is False and there is no pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum
from pathlib import Path

import numpy as np

from evac.core.camera import Camera
from evac.localize.candidates import (CandidateConfig, VoteConfig, descriptor_matches, descriptor_vote_candidates,
                                     relocalization_candidates)
from evac.localize.errors import LocalizeError
from evac.localize.mapview import LocalizationMap
from evac.localize.matching import (BowMatchConfig, Matches, ProjectionConfig, QueryFrame, match_by_bow,
                               match_by_projection, viewing_keyframes)
from evac.localize.pose import (CHI2_2DOF_95, PnPConfig, chi2_inliers, estimate_pose, pose_difference,
                                pose_information, refine_pose, spatial_support, standard_deviations)
from evac.localize.timing import StageTimer
from evac.mapping.bundle import MapBundle, load_bundle
from evac.mapping.selfcheck import require_passed
from evac.mapping.features import OrbConfig, extract


@dataclass(frozen=True, kw_only=True)
class LocalizerConfig:
    """Thresholds of single-image localization (ORB-SLAM2's where it has them; presets in
    :data:`LOCALIZER_CONFS`).

    Attributes:
        orb: detector settings for query images; None: those the map was built with.
        always_dense: describe every frame by the dense features at once, not only frames where the
            normal ones are too few or fail (saves the second extraction on blurred footage; the dense
            frames' PnP settings and spatial-support gate then apply to every frame).
        dense_fast_threshold: FAST threshold of the dense features (None: never used): motion blur and
            sensor noise leave few corners above the map's threshold (with the synthetic camera effects, 27-43 % of
            the query frames gave < 1,000 of the 1,500 features at FAST 12, 0-5 % of clean ones; with the
            ground-truth pose as prior, the map's points verified none of five such frames from the
            FAST 12 features, two from FAST 7 and four from FAST 5 with 3,000 features).
        dense_nfeatures: feature count of the dense features.
        sparse_features: a frame with fewer features than this is described by the dense features
            instead; a frame that fails with the normal ones is retried with them.
        min_parallax_deg: map points triangulated from rays spanning less are not matched (on the
            synthetic school rooms: median error 8 cm and p90 36 cm below 3 deg, 0.8 cm above 15 deg).
        candidates: candidate keyframe search.
        vote: the second candidate search when none of the first's verifies (None: none).
        bow_matching: BoW-guided matching.
        bow_covisible: covisible keyframes matched along with each candidate (0: the candidate alone,
            as ORB-SLAM; more finds more correspondences in sparse maps).
        pnp: PnP RANSAC and refinement.
        dense_pnp: the same for frames described by the dense features: a smeared corner's keypoint
            lands a few pixels off, so RANSAC accepts 8 px and the chi-square test assumes twice the
            octave's sigma (on five blurred frames whose right candidate gave 22-33 BoW matches and
            no pose, this verified four 5-11 cm off with 105-112 inliers; 8 px alone two, 4 x chi2 alone none).
        projection: search by projection of the covisible keyframes' points after the first pose.
        min_bow_matches: a candidate needs this many BoW matches to try PnP.
        min_pnp_inliers: and this many inliers after the first refinement.
        min_inliers: inliers needed to accept a pose.
        decisive_inliers: an acceptable pose with this many inliers ends the candidate search (ORB-SLAM
            stops at the first reaching ``min_inliers``); weaker ones are compared with the remaining
            candidates' and the one with most inliers wins (several keyframes that saw one sign from
            the corridor agreed on a pose 1.2 m off with 58 inliers; the right keyframe gave 73).
        max_position_std_m: largest first-order camera-centre uncertainty accepted (a pose resting on a
            small, nearly planar patch can fit 50+ inliers and still be a metre off; see
            :func:`localize.pose.standard_deviations`).
        view_max_position_std_m: the same for a pose extended by the view projection: its third to half more
            inliers shrink the uncertainty of the same geometry (as 1 / sqrt(inliers)). At 0.05 the small
            floor's seed 2 walk placed 3 frames 1.2-1.6 m off at its south-west door (0.045-0.049 m, after the
            dense retry 0.022-0.030 m); replayed over the candidates' poses, 0.03 left one (with the rival test at
            0.6 none) and cost 2 right frames of 43 on the hall's clean walk, none on office-2's.
        min_spread: least spatial support of the inliers (:func:`localize.pose.spatial_support`, at most
            5 per cell of an 8 x 6 grid): a pose resting on one sign or poster can pass the inlier count
            and the uncertainty cap 1.5 m off.
        dense_min_spread: the least spatial support on dense frames (twice the features, and the
            looser test: the four poses 0.7-1.6 m off that relocalization found on the blurred walks
            had a support of 34-38, the other 87 (0.41 m off at worst) at least 43).
        vote_min_spread: the least spatial support of poses from the vote's candidates (weaker retrieval
            evidence than the BoW groups': on the seven small-floor walks the two vote-found poses 1.1-1.3 m
            off that passed the other tests had a support of 33 and 40, those the vote added 45-81).
        max_candidates: candidates verified at most per frame.
        covisible: covisible keyframes whose points are projected.
        nearby: keyframes seeing most of the map points in view of the first pose, whose points are
            projected too (covisibility misses the keyframes of an area seen from elsewhere).
        view_projection: a hypothesis with too few inliers, or one a gate refuses, is extended by every map
            point in view of its pose (None: never): a wall the mapping walk passed along is seen from the side by
            every keyframe, so a query facing it finds its points in no nearby keyframe's viewing cone. Only then,
            so a frame placed without it is placed as before. On the tuning floors' clean walks relocalization
            went 0.217 -> 0.565 (hall-0) and 0.662 -> 0.705 (office-2), no false positive, when it was applied to
            every hypothesis (with the rival test at 0.8); a Hamming cap of 100 gave 0.58 / 0.734 but placed 5 / 3
            frames 1-7 m off (without the rival test), 50 only 0.348 / 0.669. As configured (with the direct
            matches): 0.551 / 0.705.
        rival_ratio: a pose is refused when another pose of the image (any candidate's, in any attempt), further
            than ``rival_distance_m`` or ``rival_turn_deg`` from it, has at least this fraction of its inliers
            (None: never): look-alike places and the two-fold pose of a far, flat wall give two well-supported
            poses (on office-2 a pose 3.0 m off with 103 inliers against the right one's 96). Replayed over the
            candidates' poses of the tuning walks (with ``view_max_position_std_m`` 0.03): at 0.8 the small floor's
            seed 2 walk kept 2 poses 1-1.6 m off at its south-west door (e.g. 155 inliers, the right pose's 96 in
            the first attempt), at 0.6 none; it costs 1 right frame there and 4 on the hall's clean walk.
        rival_distance_m: how far (m) another pose must be to count as a rival.
        rival_turn_deg: or how much (deg) it must be turned.
    """

    orb: OrbConfig | None = None
    always_dense: bool = False
    dense_fast_threshold: int | None = 5
    dense_nfeatures: int = 3000
    sparse_features: int = 1000
    min_parallax_deg: float = 3.0
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    vote: VoteConfig | None = field(default_factory=VoteConfig)
    bow_matching: BowMatchConfig = field(default_factory=BowMatchConfig)
    bow_covisible: int = 4
    pnp: PnPConfig = field(default_factory=PnPConfig)
    dense_pnp: PnPConfig = field(default_factory=lambda: PnPConfig(ransac_max_error_px=8.0,
                                                                   chi2_threshold=4.0 * CHI2_2DOF_95))
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    min_bow_matches: int = 15
    min_pnp_inliers: int = 10
    min_inliers: int = 50
    decisive_inliers: int = 100
    max_position_std_m: float = 0.05
    view_max_position_std_m: float = 0.03
    min_spread: int = 30
    dense_min_spread: int = 40
    vote_min_spread: int = 45
    max_candidates: int = 8
    covisible: int = 10
    nearby: int = 5
    view_projection: ProjectionConfig | None = field(
        default_factory=lambda: ProjectionConfig(window_px=6.0, min_viewing_cos=0.0, max_distance=80))
    rival_ratio: float | None = 0.6
    rival_distance_m: float = 0.5
    rival_turn_deg: float = 5.0


LOCALIZER_CONFS: dict[str, LocalizerConfig] = {
    # The measured configuration (README, localization): the map's ORB settings first, dense features
    # (FAST 5, 3,000) for a frame with < 1,000 normal ones or one that fails with them.
    "default": LocalizerConfig(),
    # Footage with sensor noise, motion blur, exposure drift and JPEG compression (`evac synth --noise
    # --blur --exposure-drift --jpeg-quality 75`), where FAST 12 found < 1,000 features on 27-43 % of the
    # frames, which "default" then extracts twice: every frame is described by the dense features at once,
    # so the dense frames' PnP (8 px RANSAC, 4 x chi-square) and support gate (40) apply to all. Measured
    # against "default" on the effects query walks seeds 2 / 11 (demo sample map, one thread, a shared
    # machine): within 0.25 m / 2 deg relocalize 0.867 / 0.946 (default 0.860 / 0.952), track 0.920 / 0.973
    # (0.920 / 0.980), 0 false positives either way; median ms per frame higher (relocalize 40 / 41 against
    # 38 / 31, track 29 / 30 against 27 / 26), relocalize p95 lower (77 / 63 against 87 / 78). So the
    # default's adaptive fallback is as accurate on these walks; this preset trades median for worst-case time.
    "effects": LocalizerConfig(always_dense=True),
}
"""Named :class:`LocalizerConfig` presets (``evac localize --conf``, ``evac serve --conf``)."""


class Stage(IntEnum):
    """How far a frame got through relocalization: the stage that lost it, or ``LOCALIZED`` (the per-frame
    funnel of ``evac localize --report``). Over several candidates and retries, the furthest counts."""

    RETRIEVAL = 0  # no candidate keyframe (neither BoW nor the descriptor vote)
    MATCHING = 1  # candidates, none with ``min_bow_matches`` BoW matches
    PNP = 2  # matches, but no PnP RANSAC pose with ``min_pnp_inliers`` chi-square inliers
    INLIERS = 3  # a PnP pose, fewer than ``min_inliers`` after projection
    GATES = 4  # enough inliers, refused by the spatial-support or uncertainty gate
    LOCALIZED = 5


@dataclass
class LocalizationResult:
    """The outcome for one image.

    Attributes:
        success: a pose was found and verified.
        pose: 4x4 camera-to-world in the floorplan frame (None on failure).
        inliers: supporting 2D-3D correspondences.
        keyframe: the matched keyframe (None when none was).
        confidence: in [0, 1]: the inlier count over 2 x ``min_inliers``, capped at 1 (0 on failure).
        position_std_m: first-order standard deviation of the camera centre (m; inf on failure).
        information: (6, 6) the pose's first-order information (:func:`evac.localize.pose.pose_information`;
            None on failure).
        timings_ms: milliseconds per stage.
        matches: the inlier correspondences (query feature, map point); for trackers.
        stage: how far the frame got (:class:`Stage`).
        candidates: the keyframes tried, in order (BoW candidates, then the vote's).
        odometry: the pose is the device's own odometry from the last visual fix (:class:`evac.localize.tracker.Tracker`), not a
            visual fix (``inliers`` and ``confidence`` 0).
    """

    success: bool
    pose: np.ndarray | None = None
    inliers: int = 0
    keyframe: int | None = None
    confidence: float = 0.0
    position_std_m: float = float("inf")
    information: np.ndarray | None = field(default=None, repr=False)
    timings_ms: dict[str, float] = field(default_factory=dict)
    matches: Matches = field(default_factory=Matches.empty, repr=False)
    stage: Stage = Stage.RETRIEVAL
    candidates: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)
    odometry: bool = False

    @property
    def x(self) -> float | None:
        """Floor position x (m)."""
        return None if self.pose is None else float(self.pose[0, 3])

    @property
    def y(self) -> float | None:
        """Floor position y (m)."""
        return None if self.pose is None else float(self.pose[1, 3])

    @property
    def heading(self) -> float | None:
        """Direction of the optical axis on the floor, radians counter-clockwise from +x."""
        return None if self.pose is None else float(np.arctan2(self.pose[1, 2], self.pose[0, 2]))

    def to_json(self) -> dict:
        """JSON-ready summary (no arrays other than the pose as nested lists)."""
        return {"success": self.success, "pose": None if self.pose is None else self.pose.tolist(),
                "x": self.x, "y": self.y, "heading": self.heading, "inliers": self.inliers,
                "keyframe": self.keyframe, "confidence": self.confidence,
                "position_std_m": self.position_std_m if self.success else None, "timings_ms": dict(self.timings_ms)}


@dataclass
class PoseHypothesis:
    """A refined world-to-camera pose with its inlier correspondences (and, once assessed, its
    information, uncertainty and spatial support); ``viewed``: extended by every map point in view."""

    cam_from_world: np.ndarray
    matches: Matches
    keyframe: int
    information: np.ndarray | None = None
    position_std_m: float = float("inf")
    spread: int = 0
    viewed: bool = False


def refine_with_matches(frame: QueryFrame, world: LocalizationMap, cam_from_world: np.ndarray, matches: Matches, *,
                        config: PnPConfig) -> tuple[np.ndarray, Matches]:
    """Motion-only refinement on a set of matches; returns the pose and the inlier matches."""
    features = frame.features
    refined = refine_pose(cam_from_world, features.xy[matches.features], world.bundle.points_xyz[matches.points],
                          features.octave[matches.features], frame.camera, config=config)
    return refined.cam_from_world, matches.subset(refined.inliers)


def taken_mask(frame: QueryFrame, matches: Matches) -> np.ndarray:
    """(n,) bool: query features already matched."""
    taken = np.zeros(len(frame.features), dtype=bool)
    taken[matches.features] = True
    return taken


def extend_by_projection(frame: QueryFrame, world: LocalizationMap, cam_from_world: np.ndarray, matches: Matches,
                         keyframes: np.ndarray | None, *, projection: ProjectionConfig, pnp: PnPConfig
                         ) -> tuple[np.ndarray, Matches]:
    """Add matches by projecting the keyframes' unmatched map points (None: every matchable map point within
    reach of the pose), then refine again."""
    centre = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    points = world.points_in_reach(centre) if keyframes is None else world.local_points(keyframes)
    candidates = np.setdiff1d(points, matches.points, assume_unique=True)
    extra = match_by_projection(frame, world, candidates, cam_from_world, taken=taken_mask(frame, matches),
                                config=projection)
    if len(extra) == 0:
        return cam_from_world, matches
    return refine_with_matches(frame, world, cam_from_world, matches.merged(extra), config=pnp)


class Localizer:
    """Localizes single images against one map bundle (loaded once).

    Picklable: only the map directory and the configuration travel; the bundle is reloaded
    where it is unpickled (e.g. in a worker process).
    """

    def __init__(self, map_dir: str | Path, *, config: LocalizerConfig = LocalizerConfig(),
                 bundle: MapBundle | None = None):
        """Arguments:
            map_dir: the map bundle folder.
            config: thresholds.
            bundle: an already loaded bundle of ``map_dir`` (skips reading it again).

        Raises:
            MapCheckError: for a bundle read from ``map_dir`` that did not pass its self-check.
        """
        self.map_dir = Path(map_dir)
        self.config = config
        if bundle is None:
            bundle = load_bundle(self.map_dir)
            require_passed(bundle.stats, self.map_dir)
        self.world = LocalizationMap(bundle, min_parallax_deg=config.min_parallax_deg)
        self.orb = config.orb or self.world.bundle.orb
        self.dense_orb = (None if config.dense_fast_threshold is None
                          else replace(self.orb, fast_threshold=config.dense_fast_threshold,
                                       nfeatures=config.dense_nfeatures))
        if config.vote is not None and self.world.keyframe_point_counts.any():
            self.world.descriptor_index()  # built at load, not on the first frame that needs it

    def __getstate__(self) -> dict:
        return {"map_dir": str(self.map_dir), "config": self.config}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["map_dir"], config=state["config"])

    def query_frame(self, image: np.ndarray, camera: Camera, *, timer: StageTimer, dense: bool = False) -> QueryFrame:
        """ORB features of an image (undistorted with ``camera``) quantised with the map's vocabulary.

        Arguments:
            dense: detect with ``dense_orb`` at once (so does ``config.always_dense``); otherwise only when
                the map's settings find fewer than ``sparse_features`` (blur, noise).
        """
        image = np.asarray(image)
        if image.ndim < 2 or image.shape[:2] != (camera.height, camera.width):
            raise LocalizeError(f"image of shape {image.shape[:2]} does not match the camera's "
                                f"{camera.height}x{camera.width}")
        with timer.stage("extract"):
            dense = dense or self.config.always_dense
            features = None if dense and self.dense_orb is not None else extract(image, self.orb, camera=camera)
            sparse = features is None or len(features) < self.config.sparse_features
            if sparse and self.dense_orb is not None:
                features = extract(image, self.dense_orb, camera=camera)
        return QueryFrame.from_features(features, camera, self.world, dense=sparse and self.dense_orb is not None)

    def denser_frame(self, image: np.ndarray, frame: QueryFrame, *, timer: StageTimer) -> QueryFrame | None:
        """The image's frame with the dense features, or None when ``frame`` has them already (or there are none)."""
        if frame.dense or self.dense_orb is None:
            return None
        return self.query_frame(image, frame.camera, timer=timer, dense=True)

    def localize(self, image: np.ndarray, camera: Camera, *, prior: np.ndarray | None = None) -> LocalizationResult:
        """Localize one image.

        Arguments:
            image: (h, w) grey or (h, w, 3) BGR uint8 image, of the camera's size.
            camera: the image's intrinsics (distortion is removed from the keypoints).
            prior: optional 4x4 camera-to-world guess; tried first by projecting the map points of the
                keyframes near it, relocalization follows if that does not verify.

        Returns:
            The result; ``success`` False (and no pose) when no pose reaches ``min_inliers``.
        """
        timer = StageTimer()
        frame = self.query_frame(image, camera, timer=timer)
        if prior is not None:
            result = self.localize_near(frame, np.linalg.inv(np.asarray(prior, dtype=float)), timer=timer)
            if result.success:
                return result
        return self.relocalize_image(image, frame, timer=timer)[0]

    def pnp_config(self, frame: QueryFrame) -> PnPConfig:
        """The PnP and refinement settings for a frame (looser for dense, i.e. blurred, ones)."""
        return self.config.dense_pnp if frame.dense else self.config.pnp

    def relocalize_image(self, image: np.ndarray, frame: QueryFrame, *, timer: StageTimer,
                         dense: QueryFrame | None = None) -> tuple[LocalizationResult, QueryFrame]:
        """Relocalize an image's frame; if that fails, once more from its dense features. The descriptor
        vote runs on the last attempt only (once per image: on the failed frames measured, +14-38 ms
        median, 42 ms at most).

        Arguments:
            dense: the image's dense frame when already extracted.

        Returns:
            The result and the frame it came from (the retry's when there was one).
        """
        rivals: list[PoseHypothesis] = []
        result = self.relocalize(frame, timer=timer, vote=frame.dense or self.dense_orb is None, rivals=rivals)
        if result.success:
            return result, frame
        retry = dense or self.denser_frame(image, frame, timer=timer)
        if retry is None:
            return result, frame
        second = self.relocalize(retry, timer=timer, rivals=rivals)
        if not second.success:
            second.stage = max(second.stage, result.stage)
            second.candidates = np.unique(np.r_[result.candidates, second.candidates])
        return second, retry

    def relocalize(self, frame: QueryFrame, *, timer: StageTimer, vote: bool = True,
                   rivals: list[PoseHypothesis] | None = None) -> LocalizationResult:
        """Place a query frame from scratch (no pose guess), or report failure.

        BoW candidates first; when none verifies and ``vote``, those of the descriptor vote (``config.vote``).

        Arguments:
            rivals: the image's poses with ``min_inliers`` found so far (an earlier attempt's); this attempt's are
                added, and a pose is refused when one of them is its rival (:meth:`has_rival`).
        """
        rivals = [] if rivals is None else rivals
        config = self.config
        with timer.stage("bow"):
            bow = frame.bow
        with timer.stage("candidates"):
            candidates = relocalization_candidates(bow, self.world, config=config.candidates)[:config.max_candidates]
        best, stage = self.best_hypothesis(frame, candidates, timer=timer, rivals=rivals)
        tried = np.asarray(candidates, dtype=np.int64)
        if best is None and vote and config.vote is not None:
            with timer.stage("vote"):
                direct = descriptor_matches(frame.features.descriptors, self.world, config=config.vote)
                voted = descriptor_vote_candidates(direct, self.world, exclude=candidates, config=config.vote)
            best, voted_stage = self.best_hypothesis(frame, voted, timer=timer, voted=True, rivals=rivals,
                                                     direct=direct if config.vote.direct else None)
            stage, tried = max(stage, voted_stage), np.r_[tried, np.asarray(voted, dtype=np.int64)]
        if best is not None:
            result = self.result(best, timer=timer)
            result.candidates = tried
            return result
        return LocalizationResult(success=False, keyframe=int(candidates[0]) if len(candidates) else None,
                                  timings_ms=dict(timer.stages), stage=stage, candidates=tried)

    def best_hypothesis(self, frame: QueryFrame, candidates: np.ndarray, *, timer: StageTimer,
                        voted: bool = False, direct: Matches | None = None,
                        rivals: list[PoseHypothesis] | None = None) -> tuple[PoseHypothesis | None, Stage]:
        """The acceptable pose with most inliers over the candidates, tried in order until a decisive one,
        and the furthest :class:`Stage` any candidate reached.

        Arguments:
            voted: the candidates came from the descriptor vote (``vote_min_spread`` applies).
            direct: 2D-3D matches over the whole map, verified first as a candidate of their own (its keyframe: the
                first candidate's).
            rivals: poses with ``min_inliers`` found before (this search's are added): none may be a rival.
        """
        config = self.config
        best: PoseHypothesis | None = None
        strong = [] if rivals is None else rivals
        reached = Stage.MATCHING if len(candidates) or direct is not None else Stage.RETRIEVAL
        sources = ([] if direct is None else [None]) + candidates.tolist()
        for keyframe in sources:
            if keyframe is None:
                hypothesis, stage = self.verify_matches(frame, direct, int(candidates[0]) if len(candidates) else -1,
                                                        timer=timer)
            else:
                hypothesis, stage = self.verify_candidate(frame, keyframe, timer=timer)
            reached = max(reached, stage)
            hypothesis = None if hypothesis is None else self.checked(frame, hypothesis, voted=voted, timer=timer)
            if hypothesis is None:
                continue
            strong.append(hypothesis)
            reached = max(reached, Stage.GATES)
            better = best is None or len(hypothesis.matches) > len(best.matches)
            if better and self.acceptable(hypothesis, frame, voted=voted):
                best = hypothesis
            if best is not None and len(best.matches) >= config.decisive_inliers:
                break
        if best is not None and self.has_rival(best, strong):
            best = None
        return best, Stage.LOCALIZED if best is not None else reached

    def checked(self, frame: QueryFrame, hypothesis: PoseHypothesis, *, voted: bool, timer: StageTimer
                ) -> PoseHypothesis | None:
        """The hypothesis assessed (:meth:`assess`); one with too few inliers or refused by a gate is first extended
        by every map point in view (``view_projection``; then ``view_max_position_std_m`` applies). None when it
        has fewer than ``min_inliers`` either way."""
        config = self.config
        local = None
        if len(hypothesis.matches) >= config.min_inliers:
            local = self.assess(frame, hypothesis, timer=timer)
            if config.view_projection is None or self.acceptable(local, frame, voted=voted):
                return local
        if config.view_projection is None:
            return None
        with timer.stage("view_projection"):
            pose, matches = extend_by_projection(frame, self.world, hypothesis.cam_from_world, hypothesis.matches,
                                                 None, projection=config.view_projection, pnp=self.pnp_config(frame))
        if len(matches) < config.min_inliers:
            return local
        return self.assess(frame, PoseHypothesis(cam_from_world=pose, matches=matches, keyframe=hypothesis.keyframe,
                                                 viewed=True), timer=timer)

    def has_rival(self, best: PoseHypothesis, others: list[PoseHypothesis]) -> bool:
        """Whether another hypothesis, a different pose (``rival_distance_m``, ``rival_turn_deg``), has at least
        ``rival_ratio`` of the best's inliers."""
        config = self.config
        if config.rival_ratio is None:
            return False
        for other in others:
            if other is best or len(other.matches) < config.rival_ratio * len(best.matches):
                continue
            step, turn = pose_difference(other.cam_from_world, best.cam_from_world)
            if step > config.rival_distance_m or turn > config.rival_turn_deg:
                return True
        return False

    def verify_candidate(self, frame: QueryFrame, keyframe: int, *, timer: StageTimer
                         ) -> tuple[PoseHypothesis | None, Stage]:
        """BoW matching (candidate + covisible group), PnP RANSAC + refinement, projection of the covisible
        keyframes' points, refinement; with the stage that stopped it (``INLIERS`` when it got through:
        the caller counts the inliers)."""
        world = self.world
        group = np.r_[keyframe, world.best_covisible(keyframe, count=self.config.bow_covisible)]
        with timer.stage("bow_matching"):
            matches = match_by_bow(frame, world, group, config=self.config.bow_matching)
        return self.verify_matches(frame, matches, keyframe, timer=timer)

    def verify_matches(self, frame: QueryFrame, matches: Matches, keyframe: int, *, timer: StageTimer
                       ) -> tuple[PoseHypothesis | None, Stage]:
        """PnP RANSAC + refinement on 2D-3D matches, projection of the points of ``keyframe`` (-1: none), its
        covisible keyframes and those viewing the pose, refinement; with the stage that stopped it (``INLIERS`` when
        it got through: the caller counts the inliers)."""
        config, world, pnp = self.config, self.world, self.pnp_config(frame)
        if len(matches) < config.min_bow_matches:
            return None, Stage.MATCHING
        with timer.stage("pnp"):
            estimate = estimate_pose(frame.features.xy[matches.features], world.bundle.points_xyz[matches.points],
                                     frame.camera, config=pnp)
        if estimate is None or estimate.num_inliers < config.min_pnp_inliers:
            return None, Stage.PNP
        pose = estimate.cam_from_world  # already refined on the RANSAC inliers: classify by chi-square
        matches = matches.subset(chi2_inliers(pose, frame.features.xy[matches.features],
                                              world.bundle.points_xyz[matches.points],
                                              frame.features.octave[matches.features], frame.camera, config=pnp))
        if len(matches) < config.min_pnp_inliers:
            return None, Stage.PNP
        anchor = [] if keyframe < 0 else np.r_[keyframe, world.best_covisible(keyframe, count=config.covisible)]
        nearby = viewing_keyframes(world, pose, frame.camera, count=config.nearby)
        local = np.unique(np.r_[anchor, nearby]).astype(np.int64)
        with timer.stage("projection"):
            pose, matches = extend_by_projection(frame, world, pose, matches, local, projection=config.projection,
                                                 pnp=pnp)
        return PoseHypothesis(cam_from_world=pose, matches=matches, keyframe=keyframe), Stage.INLIERS

    def localize_near(self, frame: QueryFrame, cam_from_world: np.ndarray, *, timer: StageTimer,
                      keyframes: int = 3) -> LocalizationResult:
        """Verify a pose guess: project the points of the keyframes that see its view, refine, count inliers."""
        world = self.world
        nearest = viewing_keyframes(world, cam_from_world, frame.camera, count=keyframes)
        if len(nearest) == 0:
            return LocalizationResult(success=False, timings_ms=dict(timer.stages), stage=Stage.RETRIEVAL)
        local = np.unique(np.concatenate([nearest] + [world.best_covisible(k, count=self.config.covisible)
                                                      for k in nearest]))
        with timer.stage("projection"):
            pose, matches = extend_by_projection(frame, world, cam_from_world, Matches.empty(), local,
                                                 projection=self.config.projection, pnp=self.pnp_config(frame))
        hypothesis = self.assess(frame, PoseHypothesis(cam_from_world=pose, matches=matches, keyframe=int(nearest[0])),
                                 timer=timer)
        if not self.acceptable(hypothesis, frame):
            stage = Stage.GATES if len(hypothesis.matches) >= self.config.min_inliers else Stage.INLIERS
            return LocalizationResult(success=False, keyframe=int(nearest[0]), timings_ms=dict(timer.stages),
                                      stage=stage)
        return self.result(hypothesis, timer=timer)

    def assess(self, frame: QueryFrame, hypothesis: PoseHypothesis, *, timer: StageTimer) -> PoseHypothesis:
        """The hypothesis with its first-order information, camera-centre uncertainty and spatial support
        filled in."""
        matches = hypothesis.matches
        if len(matches) < 4:
            return hypothesis
        with timer.stage("uncertainty"):
            information = pose_information(hypothesis.cam_from_world, frame.features.xy[matches.features],
                                           self.world.bundle.points_xyz[matches.points],
                                           frame.features.octave[matches.features], frame.camera,
                                           scale_factor=self.world.scale_factor)
        spread = spatial_support(frame.features.xy[matches.features], frame.camera)
        return replace(hypothesis, information=information, position_std_m=standard_deviations(information)[0],
                       spread=spread)

    def acceptable(self, hypothesis: PoseHypothesis, frame: QueryFrame, *, voted: bool = False) -> bool:
        """Enough inliers, spread over the image, and a well-constrained camera centre (after :meth:`assess`).

        Arguments:
            voted: the hypothesis came from a descriptor-vote candidate (``vote_min_spread`` at least).
        """
        min_spread = self.config.dense_min_spread if frame.dense else self.config.min_spread
        if voted:
            min_spread = max(min_spread, self.config.vote_min_spread)
        return (len(hypothesis.matches) >= self.config.min_inliers
                and hypothesis.spread >= min_spread
                and hypothesis.position_std_m <= (self.config.view_max_position_std_m if hypothesis.viewed
                                                  else self.config.max_position_std_m))

    def result(self, hypothesis: PoseHypothesis, *, timer: StageTimer) -> LocalizationResult:
        """A successful result from a verified hypothesis."""
        inliers = len(hypothesis.matches)
        confidence = min(1.0, inliers / (2.0 * self.config.min_inliers))
        return LocalizationResult(success=True, pose=np.linalg.inv(hypothesis.cam_from_world), inliers=inliers,
                                  keyframe=hypothesis.keyframe, confidence=confidence,
                                  position_std_m=hypothesis.position_std_m, information=hypothesis.information,
                                  timings_ms=dict(timer.stages), matches=hypothesis.matches, stage=Stage.LOCALIZED)
