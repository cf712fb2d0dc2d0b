"""``evac calibrate``: a rendered chessboard's known intrinsics recovered within 1 %."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evac.cli import main
from evac.core.calibration import Board, CalibrationError, calibrate, parse_board
from evac.core.camera import read_camera

TRUE_K = np.array([[610.0, 0.0, 318.0], [0.0, 605.0, 236.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
BOARD = Board(columns=9, rows=6, square_m=0.025)
PX_PER_M = 2000.0  # the board texture: 50 px per square


def board_texture() -> tuple[np.ndarray, np.ndarray]:
    """A 10 x 7 square chessboard with a one-square white margin, and the texture-from-board-metres map."""
    square = int(BOARD.square_m * PX_PER_M)
    cells = np.indices((BOARD.rows + 1, BOARD.columns + 1)).sum(axis=0) % 2
    texture = np.kron(1 - cells, np.ones((square, square))) * 255
    texture = np.pad(texture, square, constant_values=255).astype(np.uint8)
    # board metres (origin at the first inner corner) -> texture pixels
    texture_from_board = np.array([[PX_PER_M, 0, 2 * square], [0, PX_PER_M, 2 * square], [0, 0, 1.0]])
    return texture, texture_from_board


def render_views(count: int = 14, seed: int = 3) -> list[np.ndarray]:
    """The board seen by the true camera from ``count`` random poses (an exact homography warp, no distortion)."""
    texture, texture_from_board = board_texture()
    centre = np.array([4 * BOARD.square_m, 2.5 * BOARD.square_m, 0.0])
    rng = np.random.default_rng(seed)
    views = []
    for _ in range(count):
        rotation = Rotation.from_euler("xyz", rng.uniform([-35, -35, -20], [35, 35, 20]), degrees=True).as_matrix()
        translation = np.array([*rng.uniform(-0.04, 0.04, 2), rng.uniform(0.35, 0.55)]) - rotation @ centre
        image_from_board = TRUE_K @ np.column_stack([rotation[:, 0], rotation[:, 1], translation])
        homography = image_from_board @ np.linalg.inv(texture_from_board)
        views.append(cv2.warpPerspective(texture, homography, SIZE, flags=cv2.INTER_AREA, borderValue=160))
    return views


def test_a_rendered_chessboard_gives_back_its_intrinsics_within_1_percent(tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    for index, view in enumerate(render_views()):
        cv2.imwrite(str(folder / f"{index:03d}.png"), view)
    out = tmp_path / "camera.yaml"
    assert main(["calibrate", str(folder), "--board", "9x6", "--square", "0.025", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    camera = read_camera(out)  # OpenCV FileStorage, as the other commands take it
    assert out.read_text().startswith("%YAML")
    found = np.array([camera.fx, camera.fy, camera.cx, camera.cy])
    truth = np.array([TRUE_K[0, 0], TRUE_K[1, 1], TRUE_K[0, 2], TRUE_K[1, 2]])
    assert np.all(np.abs(found / truth - 1) < 0.01), (found, truth)
    assert summary["views"] >= 10 and summary["rms_px"] < 0.5


def test_calibration_errors():
    with pytest.raises(CalibrationError, match="9x6"):
        parse_board("nine by six")
    with pytest.raises(CalibrationError, match="found whole in 0 of 3"):
        calibrate([np.full((480, 640), 128, np.uint8)] * 3, BOARD)


def test_a_rendered_charuco_board_in_part_of_the_views_gives_back_its_intrinsics(tmp_path, capsys):
    board = Board(columns=9, rows=6, square_m=0.025, charuco="DICT_5X5_100")
    texture = board.charuco_board().generateImage((int(10 * 0.025 * PX_PER_M), int(7 * 0.025 * PX_PER_M)))
    texture = np.pad(texture, 50, constant_values=255)
    texture_from_board = np.array([[PX_PER_M, 0, 50], [0, PX_PER_M, 50], [0, 0, 1.0]])  # board origin: a corner
    rng = np.random.default_rng(4)
    folder = tmp_path / "frames"
    folder.mkdir()
    for index in range(14):
        rotation = Rotation.from_euler("xyz", rng.uniform([-35, -35, -20], [35, 35, 20]), degrees=True).as_matrix()
        shift = [0.12, 0.0] if index % 3 == 0 else [0.0, 0.0]  # every third view shows part of the board only
        translation = np.array([*(rng.uniform(-0.03, 0.03, 2) + shift), rng.uniform(0.3, 0.45)]) \
            - rotation @ np.array([0.125, 0.0875, 0.0])
        homography = TRUE_K @ np.column_stack([rotation[:, 0], rotation[:, 1], translation]) @ np.linalg.inv(
            texture_from_board)
        cv2.imwrite(str(folder / f"{index:03d}.png"),
                    cv2.warpPerspective(texture, homography, SIZE, flags=cv2.INTER_AREA, borderValue=160))
    out = tmp_path / "camera.yaml"
    assert main(["calibrate", str(folder), "--board", "9x6", "--charuco", "DICT_5X5_100", "--out", str(out),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    camera = read_camera(out)
    found = np.array([camera.fx, camera.fy, camera.cx, camera.cy])
    truth = np.array([TRUE_K[0, 0], TRUE_K[1, 1], TRUE_K[0, 2], TRUE_K[1, 2]])
    assert np.all(np.abs(found / truth - 1) < 0.01), (found, truth, summary)  # measured 0.07-0.41 % off
    assert summary["views"] == 14  # the part views (25-48 of 54 corners) count too
    with pytest.raises(CalibrationError, match="unknown ArUco dictionary"):
        Board(columns=9, rows=6, square_m=0.025, charuco="DICT_NOPE").charuco_board()
