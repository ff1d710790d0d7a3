"""Waypoint CSV export."""

from __future__ import annotations

import csv

import numpy as np
import pymap3d

from companion.export.waypoints_csv import CSV_COLUMNS, read_waypoints_csv, write_waypoints_csv
from companion.geo.frames import GeoOrigin

ORIGIN = GeoOrigin(-33.5, 151.2, 50.0)


def terrain(x, y):
    return 10.0 + 0.01 * np.asarray(x) + 0.02 * np.asarray(y)


def test_columns_and_values(tmp_path):
    wps = np.array([[0, 0, 200.0], [1000, -500, 300.0], [2000, 2000, 250.0]])
    path = write_waypoints_csv(tmp_path / "waypoints.csv", wps, ORIGIN, terrain)
    with path.open() as fh:
        header = next(csv.reader(fh))
    assert (
        tuple(header)
        == CSV_COLUMNS
        == ("index", "x_m", "y_m", "z_amsl_m", "agl_m", "lat_deg", "lon_deg")
    )
    rows = read_waypoints_csv(path)
    assert rows.shape == (3, 7)
    np.testing.assert_array_equal(rows[:, 0], [0, 1, 2])
    np.testing.assert_allclose(rows[:, 1:4], wps, atol=1e-3)
    np.testing.assert_allclose(rows[:, 4], wps[:, 2] - terrain(wps[:, 0], wps[:, 1]), atol=1e-3)
    lat, lon, _ = pymap3d.enu2geodetic(wps[:, 0], wps[:, 1], 0.0 * wps[:, 2], -33.5, 151.2, 50.0)
    np.testing.assert_allclose(rows[:, 5], lat, atol=1e-8)
    np.testing.assert_allclose(rows[:, 6], lon, atol=1e-8)


def test_agl_empty_without_terrain(tmp_path):
    path = write_waypoints_csv(tmp_path / "w.csv", [[1, 2, 3.0]], ORIGIN)
    rows = read_waypoints_csv(path)
    assert np.isnan(rows[0, 4])
