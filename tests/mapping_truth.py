"""Ground-truth helpers shared by the mapping tests: anchors from a true trajectory, distances to the true surfaces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d

from evac.core.trajectory import Trajectory
from evac.floorplan import Floorplan
from evac.synth.building import build_building


def write_anchors(truth: Trajectory, every: int, path: Path) -> Path:
    """Write anchors ``frame,x,y`` at every ``every``-th frame of the true trajectory (a person marking spots)."""
    frames = np.arange(0, len(truth), every)
    rows = [f"{f},{truth.poses[f, 0, 3]:.4f},{truth.poses[f, 1, 3]:.4f}" for f in frames]
    path.write_text("frame,x,y\n" + "\n".join(rows) + "\n")
    return path


def surface_distance(plan: Floorplan, points: np.ndarray) -> np.ndarray:
    """Distance (m) of each point to the rendered building's walls, floor and ceiling."""
    building = build_building(plan)
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(building.vertices)
    mesh.triangle.indices = o3d.core.Tensor(building.triangles)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
