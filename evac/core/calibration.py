"""Camera calibration from views of an OpenCV chessboard (``evac calibrate``).

Corners are found with ``cv2.findChessboardCorners`` and refined to sub-pixel accuracy; ``cv2.calibrateCamera``
fits the pinhole intrinsics and the k1, k2, p1, p2, k3 distortion over all views.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from evac.core.camera import Camera
from evac.core.errors import EvacError

MIN_VIEWS = 5
"""Fewest views with the whole board found: fewer leave the focal length and principal point unconstrained."""
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


class CalibrationError(EvacError):
    """A calibration that cannot be done: bad board size, too few views of the board."""


@dataclass(frozen=True, kw_only=True)
class Board:
    """A chessboard.

    Attributes:
        columns, rows: inner corners along the board's two sides (OpenCV's pattern size, e.g. 9 x 6).
        square_m: side of one square (m); it sets the units of the board poses only, not the intrinsics.
    """

    columns: int
    rows: int
    square_m: float

    def object_points(self) -> np.ndarray:
        """(columns * rows, 3) float32 corner positions on the board plane (z = 0), in OpenCV's corner order."""
        grid = np.mgrid[0 : self.columns, 0 : self.rows].T.reshape(-1, 2)
        return np.column_stack([grid * self.square_m, np.zeros(len(grid))]).astype(np.float32)


@dataclass(frozen=True)
class Calibration:
    """The result.

    Attributes:
        camera: the fitted intrinsics.
        views: views the whole board was found in (and used).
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


def find_corners(image: np.ndarray, board: Board) -> np.ndarray | None:
    """(columns * rows, 2) sub-pixel corners of the board in a grey image, or None when not all are found."""
    found, corners = cv2.findChessboardCorners(image, (board.columns, board.rows),
                                               flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    return cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA).reshape(-1, 2)


def calibrate(images: Iterable[np.ndarray], board: Board) -> Calibration:
    """Fit intrinsics to the views of ``board`` among grey ``images`` (all of one size).

    Raises:
        CalibrationError: fewer than :data:`MIN_VIEWS` views show the whole board, or the images differ in size.
    """
    corners, size, frames = [], None, 0
    for image in images:
        frames += 1
        if size is None:
            size = image.shape[::-1]
        elif image.shape[::-1] != size:
            raise CalibrationError(f"frame {frames - 1} is {image.shape[1]}x{image.shape[0]}, the first was "
                                   f"{size[0]}x{size[1]}: calibrate one camera at one resolution")
        found = find_corners(image, board)
        if found is not None:
            corners.append(found.astype(np.float32))
    if len(corners) < MIN_VIEWS:
        raise CalibrationError(f"the {board.columns}x{board.rows} board was found whole in {len(corners)} of "
                               f"{frames} frames; need {MIN_VIEWS} (show all of it, from several angles)")
    objects = [board.object_points()] * len(corners)
    rms, matrix, dist, _, _ = cv2.calibrateCamera(objects, corners, size, None, None)
    camera = Camera(width=int(size[0]), height=int(size[1]), fx=float(matrix[0, 0]), fy=float(matrix[1, 1]),
                    cx=float(matrix[0, 2]), cy=float(matrix[1, 2]), dist=np.asarray(dist, dtype=float).ravel())
    return Calibration(camera=camera, views=len(corners), frames=frames, rms_px=float(rms))
