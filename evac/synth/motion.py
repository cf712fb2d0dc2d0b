"""A person walking with a headset: timing along paths, pauses, head turns, sway and bob.

A walk is a list of legs: :class:`Stroll` (walk along a polyline, slowing for
curves, accelerating from and to rest) and :class:`LookAround` (stand and turn
the head through a list of yaw offsets). :func:`animate` times the legs, bounds
and smooths the head's angular speed, adds gait bob and sway, and samples
camera-to-world poses at the frame rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from evac.core.trajectory import Trajectory
from evac.synth.noise import value_noise

SIM_DT = 0.01
"""Time step (s) of the motion before sampling at the frame rate."""


@dataclass(frozen=True, kw_only=True)
class MotionConfig:
    """How the person moves (defaults: an adult recording calmly).

    Attributes:
        speed: walking speed range (m/s); each walk draws one, modulated slowly.
        eye_height: eye height range (m); each walk draws one.
        lateral_accel: comfortable centripetal acceleration (m/s^2) that sets speed in curves.
        accel: forward acceleration / deceleration (m/s^2).
        max_yaw_rate: bound on head yaw speed (deg/s).
        look_rate: yaw speed when deliberately looking around (deg/s).
        lookahead: the gaze leads the path by this much (m).
        bob: vertical gait bob amplitude (m) at full speed.
        sway: lateral sway amplitude (m) at full speed.
        step_rate: steps per second at full speed.
        pitch: mean head pitch (deg, negative = looking down).
        wander: amplitude of idle head yaw wandering while walking (deg).
    """

    speed: tuple[float, float] = (1.2, 1.5)
    eye_height: tuple[float, float] = (1.5, 1.8)
    lateral_accel: float = 0.5
    accel: float = 0.7
    max_yaw_rate: float = 60.0
    look_rate: float = 35.0
    lookahead: float = 1.2
    bob: float = 0.022
    sway: float = 0.018
    step_rate: float = 1.9
    pitch: float = -6.0
    wander: float = 6.0


@dataclass(frozen=True)
class Stroll:
    """Walk along a polyline (k, 2) of world points spaced a few cm apart.

    Attributes:
        path: the polyline.
        gaze: a world point (2,) the head keeps facing while walking; None: look ahead along the path.
    """

    path: np.ndarray
    gaze: np.ndarray | None = None


@dataclass(frozen=True)
class LookAround:
    """Stand at the current spot and turn the head to each yaw offset (deg) in turn.

    Attributes:
        offsets: yaw offsets from the arrival heading, visited in order (deg, left positive).
        hold: seconds to hold each offset.
        pitch: pitch offset while looking (deg).
    """

    offsets: tuple[float, ...]
    hold: float = 0.6
    pitch: float = 0.0


Leg = Stroll | LookAround


@dataclass
class _Track:
    """Motion sampled every SIM_DT: position, gaze target yaw, pitch offset, speed."""

    xy: list[np.ndarray]
    yaw: list[np.ndarray]
    pitch: list[np.ndarray]
    speed: list[np.ndarray]

    def append(self, xy: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, speed: np.ndarray) -> None:
        self.xy.append(xy)
        self.yaw.append(yaw)
        self.pitch.append(pitch)
        self.speed.append(speed)

    def last_yaw(self, default: float) -> float:
        return float(self.yaw[-1][-1]) if self.yaw else default


def animate(legs: list[Leg], *, fps: float, seed: int, max_seconds: float | None = None,
            config: MotionConfig = MotionConfig()) -> Trajectory:
    """Camera-to-world poses (OpenCV axes) of a person walking the legs, at ``fps``.

    Arguments:
        legs: strolls and look-arounds, in order; strolls must continue where the previous leg ended.
        fps: frame rate.
        seed: draws speed, eye height and the small random head motions.
        max_seconds: cut the walk after this long (None: the whole walk).
        config: motion parameters.
    """
    rng = np.random.default_rng(seed)
    speed = rng.uniform(*config.speed)
    eye = rng.uniform(*config.eye_height)
    track = _Track([], [], [], [])
    first = next((leg for leg in legs if isinstance(leg, Stroll)), None)
    start_yaw = _heading(first.path, 0, config.lookahead) if first is not None else 0.0
    position = first.path[0] if first is not None else np.zeros(2)
    for leg in legs:
        if isinstance(leg, Stroll):
            _stroll(track, leg.path, speed, config, seed, gaze=leg.gaze)
            position = leg.path[-1]
        else:
            _look(track, position, track.last_yaw(start_yaw), leg, config)
    xy = np.concatenate(track.xy)
    yaw = _bounded_yaw(np.unwrap(np.concatenate(track.yaw)), config)
    pitch = np.concatenate(track.pitch)
    moving = np.concatenate(track.speed) / speed
    t = np.arange(len(xy)) * SIM_DT
    yaw += np.radians(config.wander) * moving * _slow_noise(t, seed, 1, period=3.0)
    pitch = np.radians(config.pitch + pitch + 2.0 * _slow_noise(t, seed, 2, period=4.0))
    pitch = ndimage.gaussian_filter1d(pitch, 0.3 / SIM_DT, mode="nearest")
    phase = 2 * np.pi * config.step_rate * np.cumsum(moving) * SIM_DT
    roll = np.radians(1.0 * _slow_noise(t, seed, 3, period=5.0)) + np.radians(0.8) * moving * np.sin(phase / 2)
    pitch += np.radians(0.5) * moving * np.sin(phase)
    height = eye + config.bob * moving * np.cos(phase)
    right = np.column_stack([np.sin(yaw), -np.cos(yaw)])
    xy = xy + right * (config.sway * moving * np.sin(phase / 2))[:, None]
    duration = t[-1] if max_seconds is None else min(t[-1], max_seconds)
    frames = np.arange(0.0, duration + 1e-9, 1.0 / fps)
    sample = lambda values: np.interp(frames, t, values)
    poses = camera_poses(np.column_stack([sample(xy[:, 0]), sample(xy[:, 1]), sample(height)]),
                         sample(yaw), sample(pitch), sample(roll))
    return Trajectory(timestamps=frames, poses=poses)


def camera_poses(position: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Camera-to-world 4x4 poses (n, 4, 4), OpenCV axes, from a head's yaw/pitch/roll (rad).

    Yaw is the heading in the floor plane (0 = +x, counter-clockwise), pitch > 0 looks up,
    roll > 0 tilts the image clockwise.
    """
    forward = np.column_stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    level_right = np.column_stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)])
    level_down = np.cross(forward, level_right)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right = c * level_right + s * level_down
    down = c * level_down - s * level_right
    poses = np.tile(np.eye(4), (len(yaw), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = right, down, forward
    poses[:, :3, 3] = position
    return poses


def _heading(path: np.ndarray, index: int, lookahead: float) -> float:
    """Yaw from a path point towards the point ``lookahead`` metres further on."""
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    ahead = np.searchsorted(np.cumsum(steps), lookahead) + index
    target = path[min(ahead + 1, len(path) - 1)]
    delta = target - path[index]
    return float(np.arctan2(delta[1], delta[0]))


def _stroll(track: _Track, path: np.ndarray, speed: float, config: MotionConfig, seed: int, *,
            gaze: np.ndarray | None = None) -> None:
    """Time a walk along ``path``: curve speed limit, acceleration from rest to rest; the head looks
    ahead along the path, or at ``gaze`` when given."""
    if len(path) < 2:
        return
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    direction = np.arctan2(np.gradient(path[:, 1]), np.gradient(path[:, 0]))
    curvature = np.abs(np.gradient(np.unwrap(direction), s, edge_order=1))
    curvature = ndimage.gaussian_filter1d(curvature, 4, mode="nearest")
    cruise = speed * (1.0 + 0.05 * _slow_noise(s, seed, 4, period=6.0))
    allowed = np.minimum(cruise, np.sqrt(config.lateral_accel / np.maximum(curvature, 1e-6)))
    allowed = np.maximum(allowed, 0.35)
    v = allowed.copy()
    v[0] = v[-1] = 0.0
    for order in (range(1, len(v)), range(len(v) - 2, -1, -1)):  # acceleration limits, both ways
        prev = -1 if order.step == 1 else 1
        for i in order:
            v[i] = min(v[i], np.sqrt(v[i + prev] ** 2 + 2 * config.accel * seg[min(i, i + prev)]))
    dt = 2 * seg / np.maximum(v[1:] + v[:-1], 1e-3)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    times = np.arange(0.0, t[-1], SIM_DT)
    at = np.interp(times, t, s)
    xy = np.column_stack([np.interp(at, s, path[:, 0]), np.interp(at, s, path[:, 1])])
    if gaze is not None:
        towards = np.asarray(gaze, dtype=float) - xy
        track.append(xy, np.arctan2(towards[:, 1], towards[:, 0]), np.zeros(len(times)), np.interp(times, t, v))
        return
    ahead = np.minimum(np.searchsorted(s, at + config.lookahead), len(path) - 1)
    delta = path[ahead] - xy
    yaw = np.arctan2(delta[:, 1], delta[:, 0])
    # Near the end the lookahead point collapses onto the goal: keep the last meaningful heading.
    short = np.linalg.norm(delta, axis=1) < 0.3 * config.lookahead
    if short.any() and not short.all():
        last = np.flatnonzero(~short)[-1]
        yaw[short & (np.arange(len(yaw)) > last)] = yaw[last]
    track.append(xy, yaw, np.zeros(len(times)), np.interp(times, t, v))


def _look(track: _Track, position: np.ndarray, heading: float, leg: LookAround, config: MotionConfig) -> None:
    """Stand and turn through the offsets at the look-around rate, holding each."""
    rate = np.radians(config.look_rate)
    yaw, current = [], heading
    for offset in leg.offsets:
        target = heading + np.radians(offset)
        turn = abs(target - current)
        n = max(int(turn / rate / SIM_DT), 1)
        ease = (1 - np.cos(np.linspace(0, np.pi, n))) / 2  # cosine ease: starts and ends at rest
        yaw.append(current + (target - current) * ease)
        yaw.append(np.full(int(leg.hold / SIM_DT), target))
        current = target
    values = np.concatenate(yaw) if yaw else np.full(int(leg.hold / SIM_DT), heading)
    track.append(np.tile(position, (len(values), 1)), values, np.full(len(values), leg.pitch),
                 np.zeros(len(values)))


def _bounded_yaw(target: np.ndarray, config: MotionConfig) -> np.ndarray:
    """Follow a yaw target with bounded angular speed, then smooth the result."""
    limit = np.radians(config.max_yaw_rate) * SIM_DT
    out = np.empty_like(target)
    out[0] = target[0]
    for i in range(1, len(target)):
        out[i] = out[i - 1] + np.clip(target[i] - out[i - 1], -limit, limit)
    return ndimage.gaussian_filter1d(out, 0.15 / SIM_DT, mode="nearest")


def _slow_noise(t: np.ndarray, seed: int, salt: int, *, period: float) -> np.ndarray:
    """Smooth seeded noise in [-1, 1] varying over about ``period`` seconds (or metres)."""
    t = np.asarray(t, dtype=np.float32)
    return 2.0 * value_noise(t, np.zeros_like(t), np.uint32((seed * 31 + salt) % 2**32), cell=period) - 1.0
