"""Ray-cast rendering of a building: Embree (open3d RaycastingScene) for visibility,
numpy procedural textures for colour, exact depth for checks.

Rays are cast through every pixel of the *distorted* image: each pixel is mapped
back to its undistorted viewing ray (OpenCV's iterative inverse), so a camera
with distortion coefficients renders exactly what that lens model predicts.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np
import open3d as o3d

from evac.core.camera import Camera
from evac.synth.building import Building, SurfaceKind
from evac.synth.decals import Decals
from evac.synth.materials import Materials, room_materials
from evac.synth.texture import Hits, shade, sky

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
        centre = np.asarray(pose[:3, 3], dtype=np.float32)
        query = np.empty((len(self.rays), 6), dtype=np.float32)
        _world_rays(self.rays, np.asarray(pose[:3, :3], dtype=np.float32), centre, query)
        result = self.scene.cast_rays(o3d.core.Tensor.from_numpy(query))
        n = len(query)
        points, footprint = np.empty((n, 3), np.float32), np.empty(n, np.float32)
        surface, depth = np.empty(n, np.int32), np.empty(n, np.float32)
        _surface_hits(query, result["t_hit"].numpy(), result["primitive_ids"].numpy(),
                      result["primitive_normals"].numpy(), self.pixel_angle, self.rays[:, 2],
                      self.building.tri_surface, MIN_GRAZING_COS, points, surface, footprint, depth)
        hit = surface >= 0
        paint = shade(self.building, self.materials, Hits(points, np.maximum(surface, 0), footprint))
        colour = paint.colour(self.materials.palette)
        wall = np.flatnonzero(hit & (self.building.kind[np.maximum(surface, 0)] == SurfaceKind.WALL))
        self.decals.paint(colour, wall, surface[wall], paint.u[wall], points[wall, 2], footprint[wall],
                          paint.tone[wall])
        colour[~hit] = sky(query[~hit, 5])
        shape = (self.camera.height, self.camera.width)
        linear = np.clip(colour, 0.0, 1.0).reshape(*shape, 3)
        return Frame(image=to_bgr8(linear), depth=depth.reshape(shape), linear=linear)


@numba.njit(cache=True)
def _world_rays(rays, rotation, centre, query):  # pragma: no cover - compiled
    """Fill the (n, 6) ray query: camera centre and camera rays turned into the world."""
    for i in range(rays.shape[0]):
        for k in range(3):
            query[i, k] = centre[k]
            query[i, 3 + k] = rotation[k, 0] * rays[i, 0] + rotation[k, 1] * rays[i, 1] + rotation[k, 2] * rays[i, 2]


@numba.njit(cache=True)
def _surface_hits(query, t_hit, primitive, normals, pixel_angle, ray_z, tri_surface, min_cos,
                  points, surface, footprint, depth):  # pragma: no cover - compiled
    """Hit points, surface ids (-1: nothing hit), pixel footprints (m) and z-depths of the cast rays."""
    for i in range(query.shape[0]):
        t = t_hit[i]
        if not np.isfinite(t):
            surface[i], footprint[i], depth[i] = -1, 0.0, np.inf
            points[i, 0], points[i, 1], points[i, 2] = query[i, 0], query[i, 1], query[i, 2]
            continue
        cosine = abs(query[i, 3] * normals[i, 0] + query[i, 4] * normals[i, 1] + query[i, 5] * normals[i, 2])
        surface[i] = tri_surface[primitive[i]]
        footprint[i] = t * pixel_angle[i] / max(cosine, min_cos)
        depth[i] = t * ray_z[i]
        for k in range(3):
            points[i, k] = query[i, k] + query[i, 3 + k] * t


def to_bgr8(linear: np.ndarray) -> np.ndarray:
    """Quantise an RGB float image in [0, 1] to uint8 BGR."""
    return np.ascontiguousarray((np.clip(linear, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)[..., ::-1])
