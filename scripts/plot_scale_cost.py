"""Build and localization cost against a map's size, log-log (the figure of docs/results/mapping.md).

    python scripts/plot_scale_cost.py docs/results/scale_cost.csv docs/results/scale_cost.png

The CSV has one row per map: ``map, keyframes, build_s, peak_rss_gb, bundle_mb, load_s``, the build's
``stage_<name>_s`` columns, and ``relocalize_median_ms, relocalize_p95_ms, track_median_ms, track_p95_ms``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

BUILD = {"build_s": "build (s)", "peak_rss_gb": "peak RSS (GB)", "bundle_mb": "bundle on disk (MB)",
         "load_s": "map load, one localizer (s)"}
FRAME = {"relocalize_median_ms": "relocalize median (ms)", "relocalize_p95_ms": "relocalize p95 (ms)",
         "track_median_ms": "track median (ms)", "track_p95_ms": "track p95 (ms)"}
TARGET_MS = 60.0
"""The relocalization target per frame on one core."""


def plot(rows: list[dict[str, float]], out: Path) -> Path:
    """Two log-log panels against keyframes: building (totals and stages), and one frame on one core."""
    keyframes = [row["keyframes"] for row in rows]
    figure, (building, frame) = plt.subplots(1, 2, figsize=(13, 5))
    for key, label in BUILD.items():
        building.plot(keyframes, [row[key] for row in rows], "o-", label=label)
    for key in sorted(k for k in rows[0] if k.startswith("stage_")):
        building.plot(keyframes, [row[key] for row in rows], ".--", linewidth=0.8,
                      label=f"  stage {key[len('stage_'):-len('_s')]} (s)")
    first = rows[0]
    building.plot(keyframes, [first["build_s"] * k / first["keyframes"] for k in keyframes], ":", color="grey",
                  label="linear in keyframes")
    for key, label in FRAME.items():
        frame.plot(keyframes, [row[key] for row in rows], "o-", label=label)
    frame.axhline(TARGET_MS, color="red", linestyle=":", linewidth=0.8, label=f"{TARGET_MS:g} ms target")
    for axes, title in ((building, "building"), (frame, "localizing one frame (one core)")):
        axes.set(xscale="log", yscale="log", xlabel="keyframes", title=title)
        axes.grid(True, which="both", alpha=0.3)
        axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(out, dpi=100)
    plt.close(figure)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("table", type=Path, help="CSV, one row per map")
    parser.add_argument("out", type=Path, help="PNG to write")
    args = parser.parse_args()
    with open(args.table, newline="") as handle:
        rows = [{k: float(v) for k, v in row.items() if k != "map"} for row in csv.DictReader(handle)]
    print(plot(sorted(rows, key=lambda row: row["keyframes"]), args.out))


if __name__ == "__main__":
    main()
