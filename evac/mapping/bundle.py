"""The map bundle: everything the localizer needs, in the floorplan frame, and its on-disk format.

API (used by ``localize/``)::

    from evac.mapping.bundle import MapBundle, MapBundleError, load_bundle, save_bundle
    bundle = load_bundle("MAPDIR", floorplan=plan)   # plan optional: checks the floorplan checksum
    bundle.camera                      # evac.camera.Camera used for the mapping footage
    bundle.orb                         # mapping.features.OrbConfig the map was extracted with
    bundle.num_keyframes, bundle.num_points
    bundle.keyframe_poses              # (K, 4, 4) camera-to-world, floorplan frame, OpenCV camera axes
    bundle.keyframe_timestamps         # (K,) source-frame timestamps
    bundle.keyframe_slice(i)           # slice of keyframe i's features in the flat feature arrays
    bundle.keyframe_features(i)        # mapping.features.Features of keyframe i (xy undistorted pixels)
    bundle.feature_point               # (F,) map point id of every feature, -1 if none
    bundle.feature_word                # (F,) vocabulary word of every feature
    bundle.points_xyz                  # (P, 3) world points
    bundle.point_descriptors           # (P, 32) representative ORB descriptor
    bundle.point_normals               # (P, 3) mean viewing direction (unit)
    bundle.point_distance_range        # (P, 2) (min, max) valid viewing distance, metres
    bundle.point_observations(p)       # (keyframe ids, global feature ids) observing point p
    bundle.covisibility                # (E, 3) rows (i, j, shared points), i < j, shared >= 15
    bundle.covisible(i, n=10)          # the n keyframes best connected to i, by weight
    bundle.vocabulary                  # mapping.vocabulary.Vocabulary
    bundle.keyframe_bow(i)             # BowVector of keyframe i
    bundle.keyframe_feature_vector(i)  # FeatureVector (direct index) of keyframe i
    bundle.keyframe_database()         # KeyframeDatabase over all keyframes
    bundle.floorplan_checksum, bundle.alignment (dict), bundle.build (dict), bundle.stats (dict)

On disk, ``MAPDIR/manifest.json`` (format name and version, floorplan checksum, camera,
ORB parameters, counts, build parameters, statistics, alignment, and for every array
file its sha256, byte size, dtype and shape) plus ``MAPDIR/<name>.npy`` arrays
(``allow_pickle=False``). :func:`save_bundle` writes a temporary folder next to the
target and renames it into place; :func:`load_bundle` checks everything and raises
:class:`MapBundleError` for a missing, corrupt, truncated or incompatible bundle.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evac.core.camera import Camera
from evac.core.errors import EvacError
from evac.floorplan import Floorplan
from evac.mapping.features import DESCRIPTOR_BYTES, Features, OrbConfig
from evac.mapping.vocabulary import BowVector, FeatureVector, KeyframeDatabase, Vocabulary, VocabularyError

FORMAT_NAME = "evac-map"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"


class MapBundleError(EvacError):
    """A map bundle that is missing, corrupt, truncated or made for something else."""


@dataclass
class MapBundle:
    """A visual map in the floorplan frame. See the module docstring for the field meanings."""

    camera: Camera
    orb: OrbConfig
    keyframe_poses: np.ndarray
    keyframe_timestamps: np.ndarray
    keyframe_offsets: np.ndarray
    feature_xy: np.ndarray
    feature_octave: np.ndarray
    feature_angle: np.ndarray
    feature_descriptors: np.ndarray
    feature_point: np.ndarray
    feature_word: np.ndarray
    points_xyz: np.ndarray
    point_descriptors: np.ndarray
    point_normals: np.ndarray
    point_distance_range: np.ndarray
    covisibility: np.ndarray
    vocabulary: Vocabulary
    floorplan_checksum: str
    alignment: dict[str, Any] = field(default_factory=dict)
    build: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_consistency(self)
        self._feature_keyframe = np.repeat(np.arange(self.num_keyframes), np.diff(self.keyframe_offsets))
        observed = np.flatnonzero(self.feature_point >= 0)
        order = observed[np.argsort(self.feature_point[observed], kind="stable")]
        self._obs_features = order
        self._obs_starts = np.searchsorted(self.feature_point[order], np.arange(self.num_points + 1))
        self._bows = [self.vocabulary.bow_from_words(self.feature_word[self.keyframe_slice(i)])
                      for i in range(self.num_keyframes)]

    # --- sizes and views ---------------------------------------------------------------------

    @property
    def num_keyframes(self) -> int:
        """K."""
        return len(self.keyframe_poses)

    @property
    def num_points(self) -> int:
        """P."""
        return len(self.points_xyz)

    @property
    def num_features(self) -> int:
        """F, over all keyframes."""
        return len(self.feature_xy)

    @property
    def feature_keyframe(self) -> np.ndarray:
        """(F,) keyframe id of every feature."""
        return self._feature_keyframe

    def keyframe_slice(self, kf: int) -> slice:
        """Range of keyframe ``kf``'s features in the flat feature arrays."""
        return slice(int(self.keyframe_offsets[kf]), int(self.keyframe_offsets[kf + 1]))

    def keyframe_features(self, kf: int) -> Features:
        """The ORB features of one keyframe (response and size are not stored: zeros)."""
        s = self.keyframe_slice(kf)
        n = s.stop - s.start
        return Features(xy=self.feature_xy[s], octave=self.feature_octave[s], angle=self.feature_angle[s],
                        response=np.zeros(n, np.float32), size=np.zeros(n, np.float32),
                        descriptors=self.feature_descriptors[s])

    def point_observations(self, point: int) -> tuple[np.ndarray, np.ndarray]:
        """(keyframe ids, global feature ids) of the observations of one map point."""
        features = self._obs_features[self._obs_starts[point]:self._obs_starts[point + 1]]
        return self._feature_keyframe[features], features

    def observation_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All observations as flat arrays (point, keyframe, global feature), sorted by point."""
        features = self._obs_features
        return self.feature_point[features], self._feature_keyframe[features], features

    def covisible(self, kf: int, *, n: int = 10) -> np.ndarray:
        """Up to ``n`` keyframes sharing the most map points with ``kf`` (weight descending)."""
        edges = self.covisibility
        touching = (edges[:, 0] == kf) | (edges[:, 1] == kf)
        others = np.where(edges[touching, 0] == kf, edges[touching, 1], edges[touching, 0])
        order = np.argsort(-edges[touching, 2], kind="stable")[:n]
        return others[order]

    def keyframe_bow(self, kf: int) -> BowVector:
        """The BoW vector of keyframe ``kf``."""
        return self._bows[kf]

    def keyframe_feature_vector(self, kf: int) -> FeatureVector:
        """The direct index (vocabulary node -> feature indices local to the keyframe) of ``kf``."""
        return self.vocabulary.feature_vector_from_words(self.feature_word[self.keyframe_slice(kf)])

    def keyframe_database(self) -> KeyframeDatabase:
        """An inverted file over all keyframes."""
        database = KeyframeDatabase(self.vocabulary.num_words)
        for kf, bow in enumerate(self._bows):
            database.add(kf, bow)
        return database

    def manifest_counts(self) -> dict[str, int]:
        """Counts recorded in the manifest."""
        return {"keyframes": self.num_keyframes, "map_points": self.num_points,
                "features": self.num_features, "observations": int((self.feature_point >= 0).sum()),
                "covisibility_edges": len(self.covisibility), "words": self.vocabulary.num_words}


# --- saving ------------------------------------------------------------------------------------

_ARRAY_FIELDS = ("keyframe_poses", "keyframe_timestamps", "keyframe_offsets", "feature_xy", "feature_octave",
                 "feature_angle", "feature_descriptors", "feature_point", "feature_word", "points_xyz",
                 "point_descriptors", "point_normals", "point_distance_range", "covisibility")
_VOCAB_PREFIX = "vocabulary_"


def save_bundle(bundle: MapBundle, directory: str | Path) -> Path:
    """Write a bundle atomically: into a temporary sibling folder, then renamed onto ``directory``.

    An existing bundle at ``directory`` is replaced only once the new one is complete.
    """
    target = Path(directory).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        files = {name: _write_array(staging, name, array) for name, array in _bundle_arrays(bundle).items()}
        manifest = _manifest(bundle, files)
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n")
        _replace_directory(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target


def _bundle_arrays(bundle: MapBundle) -> dict[str, np.ndarray]:
    arrays = {name: getattr(bundle, name) for name in _ARRAY_FIELDS}
    arrays.update({_VOCAB_PREFIX + k: v for k, v in bundle.vocabulary.to_arrays().items()})
    return arrays


def _write_array(folder: Path, name: str, array: np.ndarray) -> dict[str, Any]:
    path = folder / f"{name}.npy"
    np.save(path, np.ascontiguousarray(array), allow_pickle=False)
    return {"file": path.name, "sha256": _sha256(path), "bytes": path.stat().st_size,
            "dtype": np.asarray(array).dtype.str, "shape": list(np.shape(array))}


def _manifest(bundle: MapBundle, files: dict[str, dict[str, Any]]) -> dict[str, Any]:
    cam = bundle.camera
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "floorplan_checksum": bundle.floorplan_checksum,
        "camera": {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx,
                   "cy": cam.cy, "dist": [float(d) for d in np.ravel(cam.dist)]},
        "orb": dataclasses.asdict(bundle.orb),
        "counts": bundle.manifest_counts(),
        "build": bundle.build,
        "stats": bundle.stats,
        "alignment": bundle.alignment,
        "files": files,
    }


def _replace_directory(staging: Path, target: Path) -> None:
    if not target.exists():
        os.replace(staging, target)
        return
    if not (target / MANIFEST).is_file() and any(target.iterdir()):
        raise MapBundleError(f"{target} exists and is not a map bundle; refusing to overwrite it")
    retired = target.with_name(f".{target.name}.old")
    shutil.rmtree(retired, ignore_errors=True)
    os.replace(target, retired)
    os.replace(staging, target)
    shutil.rmtree(retired, ignore_errors=True)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --- loading -----------------------------------------------------------------------------------

def read_manifest(directory: str | Path) -> dict[str, Any]:
    """The checked manifest of a bundle (format and version), without loading the arrays."""
    directory = Path(directory)
    path = directory / MANIFEST
    if not directory.is_dir():
        raise MapBundleError(f"map bundle not found: {directory} is not a folder")
    if not path.is_file():
        raise MapBundleError(f"{directory}: no {MANIFEST}; not a map bundle (or an interrupted build)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise MapBundleError(f"{path}: corrupt manifest ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise MapBundleError(f"{path}: not an {FORMAT_NAME} manifest")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise MapBundleError(f"{path}: format version {version!r} is not supported "
                             f"(this build reads version {FORMAT_VERSION}); rebuild the map")
    for key in ("floorplan_checksum", "camera", "orb", "counts", "files"):
        if key not in manifest:
            raise MapBundleError(f"{path}: manifest lacks {key!r}")
    return manifest


def load_bundle(directory: str | Path, *, floorplan: Floorplan | None = None) -> MapBundle:
    """Load and validate a bundle written by :func:`save_bundle`.

    Arguments:
        directory: the bundle folder.
        floorplan: when given, the bundle must have been built for this floorplan.
    Returns:
        The :class:`MapBundle`.
    Raises:
        MapBundleError: missing/corrupt/truncated files, checksum or shape mismatch, wrong
            format version, inconsistent contents, or another floorplan.
    """
    directory = Path(directory)
    manifest = read_manifest(directory)
    if floorplan is not None and manifest["floorplan_checksum"] != floorplan.checksum():
        raise MapBundleError(f"{directory}: the map was built for another floorplan "
                             f"(checksum {manifest['floorplan_checksum'][:12]}..., "
                             f"{floorplan.name} has {floorplan.checksum()[:12]}...)")
    arrays = {name: _read_array(directory, name, spec) for name, spec in _file_specs(manifest, directory).items()}
    try:
        vocabulary = Vocabulary.from_arrays({k[len(_VOCAB_PREFIX):]: v for k, v in arrays.items()
                                             if k.startswith(_VOCAB_PREFIX)})
        bundle = MapBundle(camera=_camera(manifest["camera"]), orb=OrbConfig(**manifest["orb"]),
                           vocabulary=vocabulary, floorplan_checksum=manifest["floorplan_checksum"],
                           alignment=manifest.get("alignment", {}), build=manifest.get("build", {}),
                           stats=manifest.get("stats", {}), **{n: arrays[n] for n in _ARRAY_FIELDS})
    except (KeyError, TypeError, ValueError, IndexError, VocabularyError, EvacError) as err:
        raise MapBundleError(f"{directory}: inconsistent bundle ({err})") from None
    if bundle.manifest_counts() != manifest["counts"]:
        raise MapBundleError(f"{directory}: counts {bundle.manifest_counts()} do not match the manifest's "
                             f"{manifest['counts']}")
    return bundle


def _file_specs(manifest: dict[str, Any], directory: Path) -> dict[str, dict[str, Any]]:
    files = manifest["files"]
    expected = set(_ARRAY_FIELDS) | {_VOCAB_PREFIX + k for k in ("node_descriptors", "children", "node_word",
                                                                  "idf", "direct_level")}
    if not isinstance(files, dict) or set(files) != expected:
        missing = sorted(expected - set(files)) if isinstance(files, dict) else sorted(expected)
        raise MapBundleError(f"{directory / MANIFEST}: file list is wrong (missing {missing})")
    return files


def _read_array(directory: Path, name: str, spec: dict[str, Any]) -> np.ndarray:
    path = directory / f"{name}.npy"
    if not path.is_file():
        raise MapBundleError(f"{directory}: array file {path.name} is missing")
    size = path.stat().st_size
    if size != spec.get("bytes"):
        raise MapBundleError(f"{path}: {size} bytes, the manifest says {spec.get('bytes')} (truncated or replaced)")
    if _sha256(path) != spec.get("sha256"):
        raise MapBundleError(f"{path}: sha256 does not match the manifest (corrupt file)")
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise MapBundleError(f"{path}: unreadable array ({err})") from None
    if array.dtype.str != spec.get("dtype") or list(array.shape) != spec.get("shape"):
        raise MapBundleError(f"{path}: {array.dtype.str} {list(array.shape)}, the manifest says "
                             f"{spec.get('dtype')} {spec.get('shape')}")
    return array


def _camera(spec: dict[str, Any]) -> Camera:
    try:
        return Camera(width=int(spec["width"]), height=int(spec["height"]), fx=float(spec["fx"]),
                      fy=float(spec["fy"]), cx=float(spec["cx"]), cy=float(spec["cy"]),
                      dist=np.asarray(spec.get("dist", [0, 0, 0, 0]), dtype=float))
    except (KeyError, TypeError, ValueError) as err:
        raise MapBundleError(f"manifest camera is invalid ({err})") from None


def _check_consistency(bundle: MapBundle) -> None:
    """Shapes and index ranges that must hold; raises :class:`MapBundleError`."""
    k, p, f = len(bundle.keyframe_poses), len(bundle.points_xyz), len(bundle.feature_xy)
    checks = [
        (bundle.keyframe_poses.shape == (k, 4, 4), "keyframe_poses must be (K, 4, 4)"),
        (bundle.keyframe_timestamps.shape == (k,), "keyframe_timestamps must be (K,)"),
        (bundle.keyframe_offsets.shape == (k + 1,) and bundle.keyframe_offsets[0] == 0
         and bundle.keyframe_offsets[-1] == f and bool(np.all(np.diff(bundle.keyframe_offsets) >= 0)),
         "keyframe_offsets must rise from 0 to the number of features"),
        (bundle.feature_xy.shape == (f, 2), "feature_xy must be (F, 2)"),
        (all(a.shape == (f,) for a in (bundle.feature_octave, bundle.feature_angle, bundle.feature_point,
                                       bundle.feature_word)), "per-feature arrays must be (F,)"),
        (bundle.feature_descriptors.shape == (f, DESCRIPTOR_BYTES) and bundle.feature_descriptors.dtype == np.uint8,
         "feature_descriptors must be (F, 32) uint8"),
        (bool(np.all((bundle.feature_point >= -1) & (bundle.feature_point < p))), "feature_point out of range"),
        (bool(np.all((bundle.feature_word >= 0) & (bundle.feature_word < bundle.vocabulary.num_words))),
         "feature_word out of the vocabulary"),
        (bundle.points_xyz.shape == (p, 3) and bundle.point_normals.shape == (p, 3)
         and bundle.point_distance_range.shape == (p, 2), "point arrays must be (P, 3) / (P, 2)"),
        (bundle.point_descriptors.shape == (p, DESCRIPTOR_BYTES), "point_descriptors must be (P, 32)"),
        (bundle.covisibility.ndim == 2 and bundle.covisibility.shape[1] == 3
         and bool(np.all((bundle.covisibility[:, :2] >= 0) & (bundle.covisibility[:, :2] < k))),
         "covisibility must be (E, 3) with keyframe ids in range"),
        (all(np.isfinite(a).all() for a in (bundle.keyframe_poses, bundle.points_xyz)), "non-finite poses or points"),
    ]
    for ok, message in checks:
        if not ok:
            raise MapBundleError(message)
