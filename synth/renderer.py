"""Ray-cast rendering of a building: Embree (open3d RaycastingScene) for visibility,
numpy procedural textures for colour, exact depth for checks.

Rays are cast through every pixel of the *distorted* image: each pixel is mapped
back to its undistorted viewing ray (OpenCV's iterative inverse), so a camera
with distortion coefficients renders exactly what that lens model predicts.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from evac.camera import Camera
from synth.building import Building, SurfaceKind
from synth.decals import Decals
from synth.materials import Materials, room_materials
from synth.texture import Hits, shade, sky

MIN_GRAZING_COS = 0.2
"""Footprint growth is capped at grazing angles (1 / 0.2 = 5x)."""


@dataclass(frozen=True)
class Frame:
    """One rendered view.

    Attributes:
        image: (h, w, 3) uint8, BGR (OpenCV order).
        depth: (h, w) float32 z-depth along the optical axis in metres; inf where no surface.
        linear: (h, w, 3) float32 RGB in [0, 1] before quantisation (for blur and exposure effects).
    """

    image: np.ndarray
    depth: np.ndarray
    linear: np.ndarray


def camera_rays(camera: Camera) -> np.ndarray:
    """Unit viewing rays (h * w, 3) in the camera frame (x right, y down, z forward), row-major.

    With distortion, each distorted pixel is undistorted exactly (iterated to 1e-12).
    """
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1)
    if camera.has_distortion:
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
            xy = cv2.undistortPointsIter(pixels.reshape(-1, 1, 2), camera.K, camera.dist, None, None, criteria)
        else:  # OpenCV 5 takes the criteria directly
            xy = cv2.undistortPoints(pixels.reshape(-1, 1, 2), camera.K, camera.dist, None, None, criteria=criteria)
        xy = xy.reshape(-1, 2)
    else:
        xy = (pixels - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
    rays = np.column_stack([xy, np.ones(len(xy))])
    return (rays / np.linalg.norm(rays, axis=1, keepdims=True)).astype(np.float32)


def pixel_angles(rays: np.ndarray, width: int, height: int) -> np.ndarray:
    """Angular size (rad) of each pixel: the larger angle to its right and lower neighbour rays."""
    grid = rays.reshape(height, width, 3)
    dx = np.linalg.norm(np.diff(grid, axis=1, append=grid[:, -2:-1]), axis=2)
    dy = np.linalg.norm(np.diff(grid, axis=0, append=grid[-2:-1]), axis=2)
    return np.maximum(np.abs(dx), np.abs(dy)).ravel().astype(np.float32)


class Renderer:
    """Renders views of one building through one camera.

    Arguments:
        building: the extruded floorplan.
        camera: intrinsics (with optional distortion).
        seed: material seed (paint and floor choices per room).
    """

    def __init__(self, building: Building, camera: Camera, *, seed: int = 0):
        self.building = building
        self.camera = camera
        self.materials: Materials = room_materials(int(building.room_of_cell.max()) + 1, seed=seed)
        self.decals = Decals(building, seed=seed)
        self.scene = o3d.t.geometry.RaycastingScene()
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(building.vertices)
        mesh.triangle.indices = o3d.core.Tensor(building.triangles)
        self.scene.add_triangles(mesh)
        self.rays = camera_rays(camera)
        self.pixel_angle = pixel_angles(self.rays, camera.width, camera.height)

    def render(self, pose: np.ndarray) -> Frame:
        """Render the view from a camera-to-world pose (4x4, OpenCV camera axes)."""
        rotation = np.asarray(pose[:3, :3], dtype=np.float32)
        centre = np.asarray(pose[:3, 3], dtype=np.float32)
        directions = np.einsum("ij,kj->ik", self.rays, rotation)  # not BLAS: its threads spin under load
        query = np.empty((len(directions), 6), dtype=np.float32)
        query[:, :3] = centre
        query[:, 3:] = directions
        result = self.scene.cast_rays(o3d.core.Tensor(query))
        t_hit = result["t_hit"].numpy()
        hit = np.isfinite(t_hit)
        distance = np.where(hit, t_hit, 0.0).astype(np.float32)
        surface = self.building.tri_surface[np.where(hit, result["primitive_ids"].numpy(), 0)]
        cosine = np.abs(np.einsum("ij,ij->i", directions, result["primitive_normals"].numpy()))
        footprint = distance * self.pixel_angle / np.maximum(cosine, MIN_GRAZING_COS)
        points = centre + directions * distance[:, None]
        paint = shade(self.building, self.materials, Hits(points, surface, footprint))
        colour = paint.colour(self.materials.palette)
        wall = np.flatnonzero(hit & (self.building.kind[surface] == SurfaceKind.WALL))
        self.decals.paint(colour, wall, surface[wall], paint.u[wall], points[wall, 2], footprint[wall],
                          paint.tone[wall])
        colour[~hit] = sky(directions[~hit, 2])
        shape = (self.camera.height, self.camera.width)
        linear = np.clip(colour, 0.0, 1.0).reshape(*shape, 3)
        depth = np.where(hit, t_hit * self.rays[:, 2], np.inf).astype(np.float32).reshape(shape)
        return Frame(image=to_bgr8(linear), depth=depth, linear=linear)


def to_bgr8(linear: np.ndarray) -> np.ndarray:
    """Quantise an RGB float image in [0, 1] to uint8 BGR."""
    return np.ascontiguousarray((np.clip(linear, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)[..., ::-1])
