"""Terrain grid, Peak mountains (eq. 1) and the nearest_spso / bilinear lookups."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import packaged_data
from companion.errors import ConfigError
from companion.geo.terrain import Peak, Terrain, load_grid, peaks_height_m, round_half_away

H32 = np.load(packaged_data("ChrismasTerrain_H.npy"))


def _ramp(lookup="bilinear", cell=2.0, ox=10.0, oy=-4.0):
    # height = 3*j + 100*i on the grid nodes (linear, so bilinear is exact inside)
    i, j = np.mgrid[0:6, 0:8]
    grid = (3.0 * j + 100.0 * i).astype(np.float32)
    return Terrain(grid=grid, cell_m=cell, origin_x_m=ox, origin_y_m=oy, lookup=lookup)


def test_reference_heights_nearest_spso():
    t = Terrain(grid=H32, cell_m=1.0, origin_x_m=1.0, origin_y_m=1.0, lookup="nearest_spso")
    h = t.height_m(np.array([200.0, 800.0]), np.array([100.0, 800.0]))
    assert h[0] == pytest.approx(216.92612, abs=5e-6)
    assert h[1] == pytest.approx(166.52745, abs=5e-6)
    # values are the float32 grid values exactly
    assert h.dtype == np.float64 and np.float32(h[0]) == h[0]


def test_round_half_away_matches_matlab():
    u = np.array([0.5, 1.5, 2.5, -0.5, -1.5, 0.49999999999999994, 2.4999999999, 3.0])
    np.testing.assert_array_equal(round_half_away(u), [1, 2, 3, -1, -2, 0, 2, 3])


def test_nearest_spso_index_formula():
    t = Terrain(grid=H32, cell_m=1.0, origin_x_m=1.0, origin_y_m=1.0, lookup="nearest_spso")
    rng = np.random.default_rng(3)
    x = rng.uniform(1, 1045, 2000)
    y = rng.uniform(1, 879, 2000)
    x[:50] = np.floor(x[:50]) + 0.5
    expect = H32[np.floor(y + 0.5).astype(int) - 1, np.floor(x + 0.5).astype(int) - 1]
    np.testing.assert_array_equal(t.height_m(x, y), expect.astype(np.float64))


def test_bilinear_exact_on_linear_field_and_nodes():
    t = _ramp()
    # node (i=2, j=3) is at x = 10 + 6, y = -4 + 4
    assert t.height_m(16.0, 0.0) == pytest.approx(3 * 3 + 100 * 2)
    x = np.array([11.0, 17.3, 23.9])
    y = np.array([-3.0, 2.2, 5.9])
    expect = 3 * (x - 10) / 2 + 100 * (y + 4) / 2
    np.testing.assert_allclose(t.height_m(x, y), expect, rtol=1e-12)


def test_edges_are_clamped():
    t = _ramp()
    xmin, xmax, ymin, ymax = t.extent
    assert (xmin, xmax, ymin, ymax) == (10.0, 24.0, -4.0, 6.0)
    assert t.height_m(-100.0, -100.0) == t.height_m(xmin, ymin) == 0.0
    assert t.height_m(1e6, 1e6) == pytest.approx(3 * 7 + 100 * 5)
    tn = _ramp("nearest_spso")
    assert tn.height_m(-100.0, 1e6) == pytest.approx(100 * 5)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=10.0, max_value=24.0), st.floats(min_value=-4.0, max_value=6.0))
def test_bilinear_between_neighbours_and_nearest_is_a_node(x, y):
    rng = np.random.default_rng(0)
    grid = rng.uniform(0, 100, (6, 8)).astype(np.float32)
    tb = Terrain(grid=grid, cell_m=2.0, origin_x_m=10.0, origin_y_m=-4.0, lookup="bilinear")
    tn = Terrain(grid=grid, cell_m=2.0, origin_x_m=10.0, origin_y_m=-4.0, lookup="nearest_spso")
    u, v = (x - 10.0) / 2.0, (y + 4.0) / 2.0
    j0, i0 = min(int(u), 6), min(int(v), 4)
    cell = grid[i0 : i0 + 2, j0 : j0 + 2]
    hb = float(tb.height_m(x, y))
    assert cell.min() - 1e-9 <= hb <= cell.max() + 1e-9
    hn = float(tn.height_m(x, y))
    assert hn in set(cell.ravel().astype(float))
    # on a node both agree
    xn, yn = 10.0 + 2.0 * round(u), -4.0 + 2.0 * round(v)
    assert float(tb.height_m(xn, yn)) == pytest.approx(float(tn.height_m(xn, yn)))


def test_peaks_eq1():
    pk = [Peak(100.0, 0.0, 0.0, 10.0, 20.0), Peak(50.0, 30.0, 0.0, 5.0, 5.0)]
    assert peaks_height_m(pk, 0.0, 0.0) == pytest.approx(100 + 50 * math.exp(-36))
    assert peaks_height_m(pk, 10.0, 20.0) == pytest.approx(100 * math.exp(-2) + 50 * math.exp(-17))
    assert peaks_height_m([], [1.0, 2.0], [3.0, 4.0]).tolist() == [0.0, 0.0]


def test_terrain_adds_peaks():
    grid = np.full((101, 101), 10.0, np.float32)
    pk = (Peak(200.0, 50.0, 50.0, 15.0, 15.0),)
    t = Terrain(grid=grid, cell_m=1.0, lookup="bilinear", peaks=pk)
    assert t.height_m(50.0, 50.0) == pytest.approx(210.0)
    # between grid nodes the rasterised peak differs from eq. (1) by <= h cell^2 / (2 s^2)
    x = np.linspace(20, 80, 97)
    y = np.linspace(30, 70, 97)
    np.testing.assert_allclose(
        t.height_m(x, y), 10 + t.peaks_height_m(x, y), atol=200 / (2 * 15**2)
    )
    np.testing.assert_allclose(t.dem_height_m(x, y), 10.0)


def test_window_and_from_file(tmp_path):
    p = tmp_path / "g.npy"
    i, j = np.mgrid[0:5, 0:7]
    np.save(p, (10 * i + j).astype(np.float32))
    t = Terrain.from_file(p, cell_m=5.0, flip_rows=True)
    assert t.shape == (5, 7)
    assert t.height_m(0.0, 0.0) == 40.0  # last file row is now at y = 0
    w = t.window(5.0, 20.0, 5.0, 10.0)
    assert w.shape == (2, 4) and w.origin_x_m == 5.0 and w.origin_y_m == 5.0
    assert w.height_m(10.0, 10.0) == t.height_m(10.0, 10.0)


def test_geotiff_reader(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "t.tif"
    arr = np.arange(12, dtype=np.float32).reshape(3, 4)
    tifffile.imwrite(p, arr)
    g, _ = load_grid(p)
    np.testing.assert_array_equal(g, arr)
    assert Terrain.from_file(p).cell_m == 1.0  # no ModelPixelScale tag


def test_bad_grids(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_grid(tmp_path / "missing.npy")
    p = tmp_path / "x.csv"
    p.write_text("1,2")
    with pytest.raises(ConfigError, match="unknown DEM format"):
        load_grid(p)
    q = tmp_path / "nan.npy"
    np.save(q, np.array([[1.0, np.nan], [1.0, 2.0]], np.float32))
    with pytest.raises(ConfigError, match="NaN"):
        load_grid(q)
    with pytest.raises(ConfigError, match="cell_m"):
        Terrain(grid=np.zeros((3, 3), np.float32), cell_m=0.0)


SHARED_TIF = "/work/shared/data/ChrismasTerrain.tif"


def test_shared_geotiff_matches_packaged_npy():
    import os

    pytest.importorskip("tifffile")
    if not os.path.exists(SHARED_TIF):
        pytest.skip("shared GeoTIFF not available")
    g, meta = load_grid(SHARED_TIF)
    np.testing.assert_array_equal(g, H32)
    assert meta["pixel_scale"][:2] == (5.0, 5.0)
    assert Terrain.from_file(SHARED_TIF).cell_m == 5.0
