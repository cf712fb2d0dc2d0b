"""The shared floorplan model: occupancy grid, exits and doors in the world frame."""

from evac.floorplan.io import load, save, validate
from evac.floorplan.model import Floorplan, FloorplanError, Region

__all__ = ["Floorplan", "FloorplanError", "Region", "load", "save", "validate"]
