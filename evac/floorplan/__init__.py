"""The shared floorplan model: occupancy grid, exits and doors in the world frame."""

from evac.floorplan.io import load, read, save, validate
from evac.floorplan.model import Floorplan, FloorplanError, Region

__all__ = ["Floorplan", "FloorplanError", "Region", "load", "read", "save", "validate"]
