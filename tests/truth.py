"""Ground-truth helpers shared by the tests: the one pose tolerance check, distances to the true surfaces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d

from evac.core.trajectory import pose_errors
from evac.floorplan import Floorplan
from evac.synth.building import build_building


def assert_poses_close(estimated: np.ndarray, truth: np.ndarray, *, translation_m: float,
                       rotation_deg: float = float("inf"), statistic: str = "max") -> tuple[np.ndarray, np.ndarray]:
    """Assert camera-to-world poses (n, 4, 4) or (4, 4) match the truth within tolerances.

    Arguments:
        estimated, truth: pose stacks (or single poses) to compare.
        translation_m: tolerance on the camera-centre distance (strict).
        rotation_deg: tolerance on the rotation angle (strict).
        statistic: ``"max"`` (every pose) or ``"median"`` of the errors is held to the tolerances.

    Returns:
        (translation errors in m, rotation errors in deg), for further checks.
    """
    estimated, truth = np.asarray(estimated, dtype=float), np.asarray(truth, dtype=float)
    if estimated.ndim == 2:
        estimated, truth = estimated[None], truth[None]
    translation, rotation = pose_errors(estimated, truth)
    reduce = {"max": np.max, "median": np.median}[statistic]
    assert reduce(translation) < translation_m, f"{statistic} position error {reduce(translation):.4g} m >= {translation_m} m"
    assert reduce(rotation) < rotation_deg, f"{statistic} rotation error {reduce(rotation):.4g} deg >= {rotation_deg} deg"
    return translation, rotation


def surface_distance(plan: Floorplan, points: np.ndarray) -> np.ndarray:
    """Distance (m) of each point to the rendered building's walls, floor and ceiling."""
    building = build_building(plan)
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(building.vertices)
    mesh.triangle.indices = o3d.core.Tensor(building.triangles)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
