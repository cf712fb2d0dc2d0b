"""PNG plots of the experiments (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, ax, path: Path, *, xlabel: str, ylabel: str, title: str) -> Path:
    """Label, lay out and write a figure, then close it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_remaining(curves: dict[str, np.ndarray], path: Path, *, title: str) -> Path:
    """Remaining people vs time, one line and 98 % band per label (rows of ``remaining_curve``)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, curve in curves.items():
        line, = ax.plot(curve[:, 0], curve[:, 1], label=label)
        ax.fill_between(curve[:, 0], curve[:, 2], curve[:, 3], color=line.get_color(), alpha=0.2)
    return _save(fig, ax, path, xlabel="time (s)", ylabel="people inside", title=title)


def plot_sweep(points: dict[str, list[tuple[float, float, float, float]]], path: Path, *, title: str) -> Path:
    """Mean egress time with 98 % CI vs density, one line per label; points are (density, mean, lo, hi)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, rows in points.items():
        d, mean, lo, hi = np.array(sorted(rows)).T
        ax.errorbar(d, mean, yerr=[mean - lo, hi - mean], marker="o", capsize=3, label=label)
    return _save(fig, ax, path, xlabel="density (people per m$^2$ of free floor)", ylabel="total egress time (s)",
                 title=title)
