"""The shared geometry: one grid/world conversion, one similarity fit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evac.core.errors import AlignmentError
from evac.core.geometry import Similarity, cell_corner, cell_of, cell_to_world, umeyama, world_to_cell

ORIGIN, RESOLUTION, ROWS = (-3.0, 2.0), 0.25, 40


def test_cell_centres_round_trip_and_row_zero_is_the_top():
    rows, cols = np.mgrid[0:ROWS, 0:7]
    xy = cell_to_world(rows, cols, ORIGIN, RESOLUTION, ROWS)
    back = world_to_cell(xy, ORIGIN, RESOLUTION, ROWS)
    assert (back[0] == rows).all() and (back[1] == cols).all()
    assert xy[0, 0, 1] > xy[-1, 0, 1]  # row 0 is the top of the image: the largest y
    np.testing.assert_allclose(cell_corner(ROWS - 1, 0, ORIGIN, RESOLUTION, ROWS), ORIGIN)  # lower-left pixel


def test_scalar_cell_agrees_with_the_array_form():
    rng = np.random.default_rng(0)
    for x, y in rng.uniform(-10, 10, size=(50, 2)):
        row, col = world_to_cell(np.array([x, y]), ORIGIN, RESOLUTION, ROWS)
        assert cell_of(x, y, *ORIGIN, RESOLUTION, ROWS) == (int(row), int(col))


@pytest.mark.parametrize("x, y", [(3e-64, 1.8e308), (np.inf, 0.0), (0.0, -np.inf), (np.nan, 1.0), (1e300, 1e300)])
def test_scalar_cell_of_an_absurd_point_is_off_the_grid(x, y):
    assert cell_of(x, y, *ORIGIN, RESOLUTION, ROWS) == (-1, -1)


@pytest.mark.parametrize("dims", [2, 3])
def test_weighted_umeyama_recovers_a_known_similarity(dims):
    rng = np.random.default_rng(dims)
    rotation = Rotation.from_euler("z" if dims == 2 else "zyx", [37] if dims == 2 else [37, 8, -5],
                                   degrees=True).as_matrix()
    truth = Similarity(scale=1.7, rotation=rotation, translation=np.array([2.0, -1.0, 0.5 if dims == 3 else 0.0]))
    source = np.column_stack([rng.uniform(-5, 5, size=(30, dims)), np.zeros((30, 3 - dims))])
    target = truth.apply_points(source)
    target[:3] += 40.0  # three gross outliers, weighted away
    weights = np.r_[np.full(3, 1e-12), np.ones(27)]
    fit = umeyama(source[:, :dims], target[:, :dims], weights=weights)
    assert fit.scale == pytest.approx(1.7, rel=1e-6)
    np.testing.assert_allclose(fit.rotation, rotation, atol=1e-6)
    np.testing.assert_allclose(fit.apply_points(source[3:]), target[3:], atol=1e-6)


def test_umeyama_refuses_coinciding_points():
    with pytest.raises(AlignmentError):
        umeyama(np.ones((4, 2)), np.zeros((4, 2)))
