"""Seeded hash noise: every texture value is computed from world coordinates, nothing is stored.

A 32-bit integer hash of lattice coordinates gives a uniform value per lattice
cell; value noise interpolates it smoothly. Because the hash has no period in
practice (2^32 lattice cells per axis), textures never repeat. Octaves finer than
a pixel's footprint fade out, which is the procedural equivalent of mipmapping.
"""

from __future__ import annotations

import numba
import numpy as np

_UNIT = np.float32(1.0 / 4294967296.0)
_PX, _PY, _PS = np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F)
_MIX = np.uint32(0x7FEB352D)


def _lattice(ix: np.ndarray, iy: np.ndarray, seed: np.ndarray | int) -> np.ndarray:
    """Linear combination of lattice coordinates and seed, modulo 2^32 (input of :func:`_mix`)."""
    with np.errstate(over="ignore"):
        return (np.asarray(ix).astype(np.int32).view(np.uint32) * _PX
                + np.asarray(iy).astype(np.int32).view(np.uint32) * _PY
                + np.asarray(seed).astype(np.uint32) * _PS)


def _mix(h: np.ndarray) -> np.ndarray:
    """Avalanche a uint32 (xorshift-multiply), in place on a fresh array."""
    with np.errstate(over="ignore"):
        h ^= h >> np.uint32(16)
        h *= _MIX
        h ^= h >> np.uint32(15)
    return h


def hash_u32(ix: np.ndarray, iy: np.ndarray, seed: np.ndarray | int) -> np.ndarray:
    """A well-mixed uint32 hash of integer lattice coordinates and a seed (all broadcastable)."""
    return _mix(np.array(_lattice(ix, iy, seed), dtype=np.uint32, copy=True))


def hash_unit(ix: np.ndarray, iy: np.ndarray, seed: np.ndarray | int) -> np.ndarray:
    """The hash as float32 uniform in [0, 1)."""
    return hash_u32(ix, iy, seed).astype(np.float32) * _UNIT


_MASK = 0xFFFFFFFF
OCTAVE_SALT = 7919
"""Seed offset between successive octaves."""


@numba.njit(cache=True)
def octave_angle(octave):
    """Turn (rad) of isotropic octave number ``octave``, so lattices of octaves never line up."""
    return 0.6 + 1.3 * octave


@numba.njit(cache=True, inline="always")
def octave_fade(footprint: float, cell: float) -> float:
    """Weight in [0, 1] of an octave of ``cell`` metres for a pixel of ``footprint`` metres (compiled).

    1 while the pixel is smaller than a third of a cell, 0 once it covers a whole cell.
    """
    weight = min(max(1.5 - footprint * 1.5 / cell, 0.0), 1.0)
    return weight * weight


@numba.njit(cache=True, inline="always")
def edge_coverage(distance: float, half_width: float, footprint: float) -> float:
    """Antialiased coverage (compiled) of a line of ``half_width`` m at ``distance`` m for a pixel footprint."""
    return min(max((half_width - distance) / max(footprint, 1e-4) + 0.5, 0.0), 1.0)


@numba.njit(cache=True, inline="always")
def hash_at(ix: int, iy: int, seed: int) -> float:
    """Uniform [0, 1) value of one lattice point (compiled): the same hash as :func:`hash_unit`."""
    h = ((ix & _MASK) * 0x8DA6B343 + (iy & _MASK) * 0xD8163841 + seed * 0xCB1AB31F) & _MASK
    h ^= h >> 16
    h = (h * 0x7FEB352D) & _MASK
    h ^= h >> 15
    return h * (1.0 / 4294967296.0)


@numba.njit(cache=True, inline="always")
def value_at(x: float, y: float, seed: int) -> float:
    """Value noise at lattice coordinates (x, y): smoothstep-interpolated corner values."""
    fx, fy = np.floor(x), np.floor(y)
    tx, ty = x - fx, y - fy
    tx = tx * tx * (3.0 - 2.0 * tx)
    ty = ty * ty * (3.0 - 2.0 * ty)
    ix, iy = int(fx), int(fy)
    a, b = hash_at(ix, iy, seed), hash_at(ix + 1, iy, seed)
    c, d = hash_at(ix, iy + 1, seed), hash_at(ix + 1, iy + 1, seed)
    bottom = a + (b - a) * tx
    return bottom + (c + (d - c) * tx - bottom) * ty


@numba.njit(cache=True)
def _value_noise(u, v, seed, inv_u, inv_v, out):  # pragma: no cover - compiled
    for i in range(u.shape[0]):
        out[i] = value_at(u[i] * inv_u, v[i] * inv_v, np.int64(seed[i]))


@numba.njit(cache=True, inline="always")
def octave_at(u: float, v: float, seed: int, footprint: float, cell: float, aspect: float, amplitude: float,
              cos_turn: float, sin_turn: float) -> float:
    """One signed, footprint-faded octave of value noise on coordinates turned by an angle (compiled)."""
    x = (cos_turn * u - sin_turn * v) / cell
    y = (sin_turn * u + cos_turn * v) / (cell * aspect)
    return octave_fade(footprint, cell) * amplitude * (2.0 * value_at(x, y, seed) - 1.0)


@numba.njit(cache=True)
def _fractal(u, v, seed, footprint, cells, amplitudes, aspect, turns, out):  # pragma: no cover - compiled
    out[:] = 0.0
    for k in range(cells.shape[0]):  # octave outside, pixels inside: the inner loop vectorises
        for i in range(u.shape[0]):
            out[i] += octave_at(u[i], v[i], np.int64(seed[i]) + OCTAVE_SALT * k, footprint[i], cells[k], aspect,
                                amplitudes[k], turns[k, 0], turns[k, 1])


def value_noise(u: np.ndarray, v: np.ndarray, seed: np.ndarray | int, *, cell: float,
                aspect: float = 1.0) -> np.ndarray:
    """Smooth value noise in [0, 1) on a lattice of ``cell`` metres (``aspect`` stretches v).

    Arguments:
        u, v: surface coordinates in metres (1-D).
        seed: per-surface seed (scalar or per point).
        cell: lattice spacing along u in metres.
        aspect: lattice spacing along v is ``cell * aspect``.
    """
    u = np.ascontiguousarray(u, dtype=np.float32)
    out = np.empty(len(u), dtype=np.float32)
    seeds = np.broadcast_to(np.asarray(seed, dtype=np.uint32), u.shape)
    _value_noise(u, np.ascontiguousarray(v, dtype=np.float32), np.ascontiguousarray(seeds), 1.0 / cell,
                 1.0 / (cell * aspect), out)
    return out


def fractal(u: np.ndarray, v: np.ndarray, seed: np.ndarray, footprint: np.ndarray,
            octaves: tuple[tuple[float, float], ...], *, aspect: float = 1.0) -> np.ndarray:
    """Sum of signed value-noise octaves ``(cell, amplitude)``, each faded by the pixel footprint.

    Isotropic octaves (``aspect`` 1) are turned by different angles so lattice axes never line up
    into visible blocks; stretched ones (grain) keep their direction.
    """
    cells = np.array([c for c, _ in octaves], dtype=np.float64)
    amplitudes = np.array([a for _, a in octaves], dtype=np.float64)
    angles = octave_angle(np.arange(len(octaves))) if aspect == 1.0 else np.zeros(len(octaves))
    turns = np.column_stack([np.cos(angles), np.sin(angles)])
    out = np.empty(len(u), dtype=np.float32)
    seeds = np.broadcast_to(np.asarray(seed, dtype=np.uint32), np.shape(u))
    _fractal(np.ascontiguousarray(u, dtype=np.float32), np.ascontiguousarray(v, dtype=np.float32),
             np.ascontiguousarray(seeds), np.ascontiguousarray(footprint, dtype=np.float32), cells, amplitudes,
             float(aspect), turns, out)
    return out
