"""Bundled floorplans and small assets."""
