"""A map's self-check: camera paths through walls or off the floor, anchors that disagree, a wrong height
or a wall residual above the limit fail; a walk along corridors and through doors passes."""

from __future__ import annotations

import numpy as np
import pytest

from evac.mapping.selfcheck import MapCheckError, SelfCheckConfig, check_map, require_passed

STEP_S = 0.5


def _walk(*corners: tuple[float, float], height: float = 1.6, step_m: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """Keyframe centres every ``step_m`` along a polyline, one per ``STEP_S``."""
    points = [np.array(corners[0], float)]
    for a, b in zip(corners, corners[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        count = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
        points += [a + (b - a) * k / count for k in range(1, count + 1)]
    xy = np.array(points)
    return np.c_[xy, np.full(len(xy), height)], np.arange(len(xy)) * STEP_S


# along the corridor (y 6.0-8.5), into room S1 through its door (x 4.125) and back out, into N3 and out
GOOD = ((1.0, 7.25), (4.1, 7.25), (4.1, 3.0), (4.1, 7.25), (19.9, 7.25), (19.9, 11.0), (19.9, 7.25), (23.0, 7.25))


def test_a_walk_along_corridors_and_through_doors_passes(small_plan):
    positions, stamps = _walk(*GOOD)
    anchors = np.arange(0, len(stamps), 20)
    check = check_map(positions, stamps, small_plan, wall_residual_m=0.03, anchor_xy=positions[anchors, :2],
                      anchor_timestamps=stamps[anchors])
    assert check.passed, check.failures
    summary = check.summary()
    assert summary["passed"] and summary["crossing_steps"] == 0 and summary["anchor_residual_p90_m"] == 0
    assert summary["camera_height_m"] == pytest.approx(1.6)


def test_a_walk_through_the_room_walls_fails_and_says_where(small_plan):
    positions, stamps = _walk((1.0, 3.0), (23.0, 3.0))  # straight through the south rooms' dividing walls
    check = check_map(positions, stamps, small_plan, wall_residual_m=0.03)
    assert not check.passed and "crosses walls" in check.failures[0]
    row, _ = small_plan.world_to_cell(np.array([[1.0, 3.0]]))
    cols = np.flatnonzero(~small_plan.free[row[0], 1:-1]) + 1  # the south rooms' two dividing walls
    walls_x = small_plan.cell_to_world(np.full(len(cols), row[0]), cols)[:, 0]
    assert len(check.crossings) == 2
    half = small_plan.resolution / 2
    for (start, end), wall in zip(sorted(check.crossings.tolist()), walls_x):  # each step reaches into its wall
        assert start[0] <= wall + half and end[0] >= wall - half


def test_a_path_off_the_floor_fails(small_plan):
    positions, stamps = _walk((1.0, 7.25), (23.0, 7.25))
    positions[:, 1] += 10.0  # 10 m north: beyond the map's edge
    check = check_map(positions, stamps, small_plan, wall_residual_m=0.03)
    assert not check.passed and check.off_floor.all()
    assert any("off the walkable floor" in failure for failure in check.failures)


def test_anchors_that_disagree_with_the_path_fail(small_plan):
    positions, stamps = _walk(*GOOD)
    anchors = np.arange(0, len(stamps), 10)
    shuffled = np.random.default_rng(0).permutation(positions[anchors, :2])
    check = check_map(positions, stamps, small_plan, wall_residual_m=0.03, anchor_xy=shuffled,
                      anchor_timestamps=stamps[anchors])
    assert check.failures == [check.failures[0]] and "anchors are up to" in check.failures[0]


@pytest.mark.parametrize(("height", "residual", "words"), [(3.5, 0.03, "above the floor"),
                                                           (1.6, 0.6, "walls are 0.60 m")])
def test_a_wrong_height_or_wall_residual_fails(small_plan, height, residual, words):
    positions, stamps = _walk(*GOOD, height=height)
    check = check_map(positions, stamps, small_plan, wall_residual_m=residual)
    assert len(check.failures) == 1 and words in check.failures[0]


def test_the_limits_are_the_config(small_plan):
    positions, stamps = _walk((1.0, 3.0), (23.0, 3.0))
    assert check_map(positions, stamps, small_plan, wall_residual_m=0.03,
                     config=SelfCheckConfig(max_crossing_fraction=0.1)).passed


def test_bundles_that_did_not_pass_are_refused():
    require_passed({"selfcheck": {"passed": True, "failures": []}}, "m")
    with pytest.raises(MapCheckError, match="records no self-check"):
        require_passed({}, "m")
    with pytest.raises(MapCheckError, match="did not pass its self-check: the camera path crosses walls"):
        require_passed({"selfcheck": {"passed": False, "failures": ["the camera path crosses walls"]}}, "m")
