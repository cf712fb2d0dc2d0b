"""Camera calibration from views of an OpenCV chessboard or ChArUco board (``evac calibrate``).

Chessboard corners are found with ``cv2.findChessboardCorners`` (the whole board must be in view) and
refined to sub-pixel accuracy; ChArUco corners with ``cv2.aruco.CharucoDetector`` (part of the board is
enough: each marker names its corners). ``cv2.calibrateCamera`` fits the pinhole intrinsics and the k1,
k2, p1, p2, k3 distortion over all views.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from evac.core.camera import Camera
from evac.core.errors import EvacError

MIN_VIEWS = 5
"""Fewest views with the board found: fewer leave the focal length and principal point unconstrained."""
MIN_CHARUCO_CORNERS = 8
"""A ChArUco view counts with at least this many corners (a homography needs 4; more constrain the lens)."""
MARKER_SHARE = 0.7
"""A ChArUco marker's side over its square's, unless given (OpenCV's examples use 0.04 / 0.06 m ~ 0.67)."""
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


class CalibrationError(EvacError):
    """A calibration that cannot be done: bad board size, too few views of the board."""


@dataclass(frozen=True, kw_only=True)
class Board:
    """A chessboard.

    Attributes:
        columns, rows: inner corners along the board's two sides (OpenCV's pattern size, e.g. 9 x 6).
        square_m: side of one square (m); it sets the units of the board poses only, not the intrinsics.
        charuco: for a ChArUco board, its ArUco dictionary (an OpenCV name such as ``DICT_5X5_100``).
        marker_m: a ChArUco marker's side (m; default :data:`MARKER_SHARE` of the square).
    """

    columns: int
    rows: int
    square_m: float
    charuco: str | None = None
    marker_m: float | None = None

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV ChArUco board (squares = inner corners + 1 per side)."""
        code = getattr(cv2.aruco, str(self.charuco), None)
        if not isinstance(code, int) or not str(self.charuco).startswith("DICT_"):
            raise CalibrationError(f"unknown ArUco dictionary {self.charuco!r}: use an OpenCV name such as "
                                   "DICT_4X4_50, DICT_5X5_100 or DICT_6X6_250")
        marker = self.marker_m or MARKER_SHARE * self.square_m
        return cv2.aruco.CharucoBoard((self.columns + 1, self.rows + 1), self.square_m, marker,
                                      cv2.aruco.getPredefinedDictionary(code))

    def object_points(self) -> np.ndarray:
        """(columns * rows, 3) float32 corner positions on the board plane (z = 0), in OpenCV's corner order."""
        grid = np.mgrid[0 : self.columns, 0 : self.rows].T.reshape(-1, 2)
        return np.column_stack([grid * self.square_m, np.zeros(len(grid))]).astype(np.float32)


@dataclass(frozen=True)
class Calibration:
    """The result.

    Attributes:
        camera: the fitted intrinsics.
        views: views the board was found in (and used).
        frames: frames looked at.
        rms_px: RMS reprojection error of the corners (px).
    """

    camera: Camera
    views: int
    frames: int
    rms_px: float


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6): inner corners along the two sides."""
    try:
        columns, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CalibrationError(f"the board is COLUMNSxROWS inner corners, e.g. 9x6; got {text!r}") from None
    if columns < 3 or rows < 3 or columns == rows:
        raise CalibrationError(f"the board needs at least 3x3 inner corners and an unequal count per side "
                               f"(to tell its orientation); got {text!r}")
    return columns, rows


def find_corners(image: np.ndarray, board: Board, detector: cv2.aruco.CharucoDetector | None = None
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """The board's corners in a grey image as (object points (n, 3), image points (n, 2)) float32, or None.

    Arguments:
        detector: the ChArUco detector of a ChArUco board (None: a chessboard, found only whole).
    """
    if detector is not None:
        corners, ids, _, _ = detector.detectBoard(image)
        if corners is None or len(corners) < MIN_CHARUCO_CORNERS:
            return None
        objects, points = detector.getBoard().matchImagePoints(corners, ids)
        return objects.reshape(-1, 3).astype(np.float32), points.reshape(-1, 2).astype(np.float32)
    found, corners = cv2.findChessboardCorners(image, (board.columns, board.rows),
                                               flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    corners = cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA).reshape(-1, 2)
    return board.object_points(), corners.astype(np.float32)


def calibrate(images: Iterable[np.ndarray], board: Board) -> Calibration:
    """Fit intrinsics to the views of ``board`` among grey ``images`` (all of one size).

    Raises:
        CalibrationError: fewer than :data:`MIN_VIEWS` views show the whole board, or the images differ in size.
    """
    detector = cv2.aruco.CharucoDetector(board.charuco_board()) if board.charuco else None
    views, size, frames = [], None, 0
    for image in images:
        frames += 1
        if size is None:
            size = image.shape[::-1]
        elif image.shape[::-1] != size:
            raise CalibrationError(f"frame {frames - 1} is {image.shape[1]}x{image.shape[0]}, the first was "
                                   f"{size[0]}x{size[1]}: calibrate one camera at one resolution")
        found = find_corners(image, board, detector)
        if found is not None:
            views.append(found)
    if len(views) < MIN_VIEWS:
        seen = "with enough corners" if detector is not None else "whole"
        raise CalibrationError(f"the {board.columns}x{board.rows} board was found {seen} in {len(views)} of "
                               f"{frames} frames; need {MIN_VIEWS} (show it from several angles)")
    rms, matrix, dist, _, _ = cv2.calibrateCamera([v[0] for v in views], [v[1] for v in views], size, None, None)
    camera = Camera(width=int(size[0]), height=int(size[1]), fx=float(matrix[0, 0]), fy=float(matrix[1, 1]),
                    cx=float(matrix[0, 2]), cy=float(matrix[1, 2]), dist=np.asarray(dist, dtype=float).ravel())
    return Calibration(camera=camera, views=len(views), frames=frames, rms_px=float(rms))
