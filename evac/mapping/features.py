"""ORB features and binary-descriptor matching, shared by mapping and the localizer.

- :func:`extract` runs ``cv2.ORB`` on a grey image and returns :class:`Features`
  (optionally with undistorted keypoint coordinates, given a :class:`evac.camera.Camera`).
- :func:`hamming` / :func:`hamming_pairs`: Hamming distances (numpy popcount on uint64 words),
  for small sets (BoW-guided matching inside one vocabulary node).
- :func:`match`: nearest/second-nearest matching with a ratio test and a distance cap,
  optionally mutual, on faiss ``IndexBinaryFlat`` (1500 x 1500 on one thread: faiss 2.8 ms,
  cv2.BFMatcher knn 13 ms, numpy popcount 300 ms).

pycolmap's own matcher aborts the process on ORB descriptors: always match here.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import faiss
import numpy as np

from evac.core.camera import Camera
from evac.core.errors import EvacError

DESCRIPTOR_BYTES = 32


class FeatureError(EvacError):
    """An image or descriptor array that cannot be used."""


@dataclass(frozen=True, kw_only=True)
class OrbConfig:
    """Parameters of ``cv2.ORB_create`` (ORB-SLAM's defaults where they differ from OpenCV's).

    Attributes:
        nfeatures: keypoints kept per image (this project's choice; ORB-SLAM2's example settings use 1,000-2,000).
        scale_factor: ratio between pyramid levels (ORB-SLAM's 1.2).
        nlevels: pyramid levels (ORB-SLAM's 8).
        fast_threshold: FAST corner threshold in intensity levels (this project's choice; OpenCV's default
            is 20; localization's dense features go down to 5).
        edge_threshold: border in pixels where no keypoint is detected (ORB-SLAM's ``EDGE_THRESHOLD`` 19).
        patch_size: side in pixels of the patch the descriptor samples (ORB-SLAM's ``PATCH_SIZE`` 31).
    """

    nfeatures: int = 1500
    scale_factor: float = 1.2
    nlevels: int = 8
    fast_threshold: int = 12
    edge_threshold: int = 19
    patch_size: int = 31

    def create(self) -> cv2.ORB:
        """A configured ``cv2.ORB`` detector."""
        return cv2.ORB_create(nfeatures=self.nfeatures, scaleFactor=self.scale_factor, nlevels=self.nlevels,
                              edgeThreshold=self.edge_threshold, patchSize=self.patch_size,
                              fastThreshold=self.fast_threshold)


@dataclass
class Features:
    """ORB keypoints of one image.

    Attributes:
        xy: (n, 2) float32 pixel coordinates (undistorted when extracted with a camera).
        octave: (n,) int pyramid level.
        angle: (n,) float32 orientation in degrees.
        response: (n,) float32 FAST/Harris response.
        size: (n,) float32 diameter of the keypoint neighbourhood.
        descriptors: (n, 32) uint8 ORB descriptors.
    """

    xy: np.ndarray
    octave: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    size: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


def extract(image: np.ndarray, config: OrbConfig = OrbConfig(), *, camera: Camera | None = None) -> Features:
    """ORB keypoints and descriptors of a grey (or BGR) image.

    Arguments:
        image: (h, w) uint8 grey image, or (h, w, 3) BGR (converted to grey).
        config: detector parameters.
        camera: when given and it has distortion, keypoint coordinates are undistorted
            (pixel coordinates of the ideal pinhole camera with the same K).
    Returns:
        The image's :class:`Features` (possibly empty).
    """
    grey = _as_grey(image)
    keypoints, descriptors = config.create().detectAndCompute(grey, None)
    if not keypoints:
        return _empty_features()
    xy = np.array([k.pt for k in keypoints], dtype=np.float32)
    if camera is not None and camera.has_distortion:
        xy = undistort_points(xy, camera)
    return Features(
        xy=xy,
        octave=np.array([k.octave for k in keypoints], dtype=np.int32),
        angle=np.array([k.angle for k in keypoints], dtype=np.float32),
        response=np.array([k.response for k in keypoints], dtype=np.float32),
        size=np.array([k.size for k in keypoints], dtype=np.float32),
        descriptors=np.ascontiguousarray(descriptors, dtype=np.uint8),
    )


def undistort_points(xy: np.ndarray, camera: Camera) -> np.ndarray:
    """Pixel coordinates (n, 2) with the camera's lens distortion removed (same K)."""
    points = np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(points, camera.K, np.asarray(camera.dist, dtype=np.float64), P=camera.K)
    return ideal.reshape(-1, 2).astype(np.float32)


def _as_grey(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2 or image.size == 0:
        raise FeatureError(f"expected a grey or BGR image, got an array of shape {image.shape}")
    if image.dtype != np.uint8:
        raise FeatureError(f"expected an 8-bit image, got dtype {image.dtype}")
    return image


def _empty_features() -> Features:
    return Features(xy=np.zeros((0, 2), np.float32), octave=np.zeros(0, np.int32),
                    angle=np.zeros(0, np.float32), response=np.zeros(0, np.float32),
                    size=np.zeros(0, np.float32), descriptors=np.zeros((0, DESCRIPTOR_BYTES), np.uint8))


# --- Hamming distances -----------------------------------------------------------------------


def check_descriptors(descriptors: np.ndarray) -> np.ndarray:
    """The array as contiguous (n, 32) uint8, or a :class:`FeatureError`."""
    descriptors = np.asarray(descriptors)
    if descriptors.ndim != 2 or descriptors.shape[1] != DESCRIPTOR_BYTES or descriptors.dtype != np.uint8:
        raise FeatureError(f"descriptors must be (n, {DESCRIPTOR_BYTES}) uint8, "
                           f"got {descriptors.shape} {descriptors.dtype}")
    return np.ascontiguousarray(descriptors)


def hamming(a: np.ndarray, b: np.ndarray, *, block: int = 512) -> np.ndarray:
    """All pairwise Hamming distances between binary descriptors (for small sets; see :func:`match`).

    Arguments:
        a: (n, 32) uint8.
        b: (m, 32) uint8.
        block: rows of ``a`` handled at once (bounds memory to block*m*32 bytes).
    Returns:
        (n, m) int32 distances in bits (0..256).
    """
    a64, b64 = check_descriptors(a).view(np.uint64), check_descriptors(b).view(np.uint64)
    out = np.empty((len(a64), len(b64)), dtype=np.int32)
    for start in range(0, len(a64), block):
        out[start:start + block] = np.bitwise_count(a64[start:start + block, None, :] ^ b64[None]).sum(axis=2)
    return out


def hamming_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamming distances between equally long descriptor arrays (n, 32) -> (n,)."""
    a64, b64 = check_descriptors(a).view(np.uint64), check_descriptors(b).view(np.uint64)
    return np.bitwise_count(a64 ^ b64).sum(axis=1).astype(np.int32)


def nearest_two(queries: np.ndarray, database: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two nearest database descriptors of every query (faiss ``IndexBinaryFlat``).

    Returns:
        (indices, distances), both (n, 2) int64; with a one-row database the second
        column is index -1, distance 257.
    """
    faiss.omp_set_num_threads(1)  # OpenMP spinning costs far more than it gains at these sizes
    index = faiss.IndexBinaryFlat(8 * DESCRIPTOR_BYTES)
    index.add(check_descriptors(database))
    distances, indices = index.search(check_descriptors(queries), 2)
    missing = indices < 0
    distances[missing] = 8 * DESCRIPTOR_BYTES + 1
    return indices.astype(np.int64), distances.astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class MatchConfig:
    """Nearest-neighbour matching rules (ORB-SLAM's: ratio 0.75, TH_LOW 50 bits).

    Attributes:
        ratio: best / second-best Hamming distance cap (ORB-SLAM's 0.75).
        max_distance: Hamming distance cap in bits (ORB-SLAM's ``TH_LOW`` = 50).
        mutual: keep only mutual nearest neighbours (a cross check ORB-SLAM does not make).
    """

    ratio: float = 0.75
    max_distance: int = 50
    mutual: bool = True


def match(a: np.ndarray, b: np.ndarray, config: MatchConfig = MatchConfig()) -> np.ndarray:
    """Match descriptors ``a`` to ``b`` by nearest neighbour with a ratio test.

    Arguments:
        a: (n, 32) uint8 query descriptors.
        b: (m, 32) uint8 train descriptors.
        config: ratio, distance cap and whether matches must be mutual nearest neighbours.
    Returns:
        (k, 3) int64 array of ``(index_in_a, index_in_b, distance)`` rows, sorted by index in a.
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    indices, distances = nearest_two(a, b)
    rows = np.arange(len(a))
    keep = (distances[:, 0] <= config.max_distance) & (distances[:, 0] < config.ratio * distances[:, 1])
    if config.mutual:
        back, _ = nearest_two(b, a)
        keep &= back[indices[:, 0], 0] == rows
    return np.stack([rows[keep], indices[keep, 0], distances[keep, 0]], axis=1)
