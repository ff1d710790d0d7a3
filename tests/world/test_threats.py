"""Static cylinder threats."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.world.threats import Cylinder, Threats, point_segment_distance_2d


def test_arrays_and_height():
    t = Threats([Cylinder(1.0, 2.0, 3.0), Cylinder(4.0, 5.0, 6.0, 7.0)])
    assert len(t) == 2
    np.testing.assert_array_equal(t.cx_m, [1.0, 4.0])
    np.testing.assert_array_equal(t.radius_m, [3.0, 6.0])
    assert math.isinf(t.height_m[0]) and t.height_m[1] == 7.0
    assert t[1].cy_m == 5.0 and [c.cx_m for c in t] == [1.0, 4.0]
    with pytest.raises(ValueError):
        t.cx_m[0] = 3.0


def test_inside_and_clearance():
    t = Threats.from_rows([(0, 0, 10), (100, 0, 5, 50)])
    assert t.inside(np.array([0.0, 9.9, 10.0, 103.0]), np.zeros(4)).tolist() == [
        True,
        True,
        False,
        True,
    ]
    np.testing.assert_allclose(t.clearance_m(20.0, 0.0), [10.0, 75.0])
    assert Threats().inside(np.zeros(3), np.zeros(3)).tolist() == [False] * 3


def test_segment_distance():
    t = Threats.from_rows([(5, 3, 1), (20, 0, 1)])
    d = t.segment_distance_m(0.0, 0.0, 10.0, 0.0)
    np.testing.assert_allclose(d, [3.0, 10.0])
    # vectorised over (P, S)
    ax = np.zeros((4, 2))
    d = t.segment_distance_m(ax, ax, ax + 10, ax)
    assert d.shape == (4, 2, 2)


def test_point_segment_distance_degenerate():
    assert point_segment_distance_2d(3, 4, 0, 0, 0, 0) == pytest.approx(5.0)
    assert point_segment_distance_2d(-3, 4, 0, 0, 10, 0) == pytest.approx(5.0)
    assert point_segment_distance_2d(13, 4, 0, 0, 10, 0) == pytest.approx(5.0)
