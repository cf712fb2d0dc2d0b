"""Seeded hash noise: every texture value is computed from world coordinates, nothing is stored.

A 32-bit integer hash of lattice coordinates gives a uniform value per lattice
cell; value noise interpolates it smoothly. Because the hash has no period in
practice (2^32 lattice cells per axis), textures never repeat. Octaves finer than
a pixel's footprint fade out, which is the procedural equivalent of mipmapping.
"""

from __future__ import annotations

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


def value_noise(u: np.ndarray, v: np.ndarray, seed: np.ndarray | int, *, cell: float,
                aspect: float = 1.0) -> np.ndarray:
    """Smooth value noise in [0, 1) on a lattice of ``cell`` metres (``aspect`` stretches v).

    Arguments:
        u, v: surface coordinates in metres.
        seed: per-surface seed (scalar or per point).
        cell: lattice spacing along u in metres.
        aspect: lattice spacing along v is ``cell * aspect``.
    """
    x = u * np.float32(1.0 / cell)
    y = v * np.float32(1.0 / (cell * aspect))
    fx, fy = np.floor(x), np.floor(y)
    tx, ty = x - fx, y - fy
    tx = tx * tx * (3 - 2 * tx)
    ty = ty * ty * (3 - 2 * ty)
    base = _lattice(fx, fy, seed)
    with np.errstate(over="ignore"):
        a, b = _mix(base.copy()).astype(np.float32), _mix(base + _PX).astype(np.float32)
        c, d = _mix(base + _PY).astype(np.float32), _mix(base + (_PX + _PY)).astype(np.float32)
    bottom = a + (b - a) * tx
    top = c + (d - c) * tx
    return (bottom + (top - bottom) * ty) * _UNIT


def footprint_fade(footprint: np.ndarray, cell: float) -> np.ndarray:
    """Weight in [0, 1] of an octave of ``cell`` metres for pixels of ``footprint`` metres.

    1 while the pixel is smaller than a third of a cell, 0 once it covers a whole cell.
    """
    return np.clip(1.5 - footprint * np.float32(1.5 / cell), 0.0, 1.0) ** 2


def line_coverage(distance: np.ndarray, half_width: float, footprint: np.ndarray) -> np.ndarray:
    """Antialiased coverage of a line of ``half_width`` m at ``distance`` m for a pixel footprint."""
    return np.clip((half_width - distance) / np.maximum(footprint, 1e-4) + 0.5, 0.0, 1.0)
