"""``evac localize`` refuses bad input with one line and exit code 2."""

from __future__ import annotations

import cv2
import numpy as np

from evac.core.camera import Camera, write_camera
from evac.cli import main


def test_missing_map_is_a_one_line_error(tmp_path, capsys):
    camera = write_camera(tmp_path / "camera.yaml", Camera.from_hfov(640, 480, 65.0))
    (tmp_path / "frames").mkdir()
    cv2.imwrite(str(tmp_path / "frames" / "000000.png"), np.zeros((480, 640), np.uint8))
    code = main(["localize", "--map", str(tmp_path / "nomap"), "--footage", str(tmp_path / "frames"),
                 "--camera", str(camera), "--out", str(tmp_path / "out.txt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "map bundle not found" in err[0]


def test_report_without_ground_truth_is_refused(tmp_path, capsys):
    camera = write_camera(tmp_path / "camera.yaml", Camera.from_hfov(640, 480, 65.0))
    code = main(["localize", "--map", str(tmp_path), "--footage", str(tmp_path), "--camera", str(camera),
                 "--out", str(tmp_path / "out.txt"), "--report", str(tmp_path / "report.json")])
    assert code == 2 and "--report needs --gt" in capsys.readouterr().err


def test_device_poses_without_tracking_are_refused(tmp_path, capsys):
    camera = write_camera(tmp_path / "camera.yaml", Camera.from_hfov(640, 480, 65.0))
    code = main(["localize", "--map", str(tmp_path), "--footage", str(tmp_path), "--camera", str(camera),
                 "--out", str(tmp_path / "out.txt"), "--device-poses", str(tmp_path / "poses.txt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--device-poses needs --mode track" in err[0]


def test_positional_map_still_works_and_warns_once(tmp_path, capsys):
    camera = write_camera(tmp_path / "camera.yaml", Camera.from_hfov(640, 480, 65.0))
    code = main(["localize", str(tmp_path / "nomap"), "--footage", str(tmp_path), "--camera", str(camera),
                 "--out", str(tmp_path / "out.txt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 2 and err[1].startswith("evac: error:")  # the warning, then the error
    assert err[0] == (f"evac: warning: 'evac localize {tmp_path / 'nomap'}' is deprecated; "
                      f"use 'evac localize --map {tmp_path / 'nomap'}'")


def test_unknown_localizer_preset_is_a_one_line_error(tmp_path, capsys):
    camera = write_camera(tmp_path / "camera.yaml", Camera.from_hfov(640, 480, 65.0))
    code = main(["localize", "--map", str(tmp_path), "--footage", str(tmp_path), "--camera", str(camera),
                 "--out", str(tmp_path / "out.txt"), "--conf", "blurry"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "unknown preset 'blurry'" in err[0] and "effects" in err[0]
