"""Synthetic headset walkthrough footage with exact ground truth.

``render_walk(floorplan_yaml, out_dir, walk=..., seconds=..., fps=..., seed=...)`` renders a
footage folder; ``cached_walk(floorplan_yaml, ...)`` returns one from the cache, rendering it
first if needed. ``Renderer`` renders single views (image + depth) for checks.
"""

from evac.synth.building import Building, BuildingConfig, build_building
from evac.synth.footage import FootageSpec, SYNTH_VERSION, cached_walk, read_depth, render_walk
from evac.synth.renderer import Frame, Renderer
from evac.synth.walk import WalkKind, make_walk

__all__ = ["Building", "BuildingConfig", "FootageSpec", "Frame", "Renderer", "SYNTH_VERSION", "WalkKind",
           "build_building", "cached_walk", "make_walk", "read_depth", "render_walk"]
