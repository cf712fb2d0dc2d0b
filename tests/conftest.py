"""Shared fixtures: bundled floorplans and the paper's reference floor from ../shared."""

from __future__ import annotations

from pathlib import Path

import pytest

from evac import floorplan
from evac.floorplan.bundled import path as bundled_path

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PAPER_MAP = SHARED / "floorplans" / "paper_school" / "map.yaml"


@pytest.fixture(scope="session")
def small_plan() -> floorplan.Floorplan:
    """The bundled 24 m x 14 m test floor."""
    return floorplan.load(bundled_path("small"))


@pytest.fixture(scope="session")
def school_plan() -> floorplan.Floorplan:
    """The bundled 100 m x 100 m school floor."""
    return floorplan.load(bundled_path("school"))


@pytest.fixture(scope="session")
def paper_plan() -> floorplan.Floorplan:
    """The paper's own floor from ../shared; the test is skipped where it is absent."""
    if not PAPER_MAP.is_file():
        pytest.skip("../shared/floorplans/paper_school is not present")
    return floorplan.load(PAPER_MAP)
