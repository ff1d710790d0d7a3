"""GeoJSON export: structure, WGS84 coordinates, AMSL altitudes in properties."""

from __future__ import annotations

import json

import numpy as np
import pymap3d
import pytest

from companion.export.geojson import path_feature_collection, write_path_geojson
from companion.geo.frames import GeoOrigin

ORIGIN = GeoOrigin(47.0, 8.0, 400.0)


def flat(x, y):
    return np.full(np.broadcast(np.asarray(x), np.asarray(y)).shape, 300.0)


def test_feature_collection_roles_and_altitudes(tmp_path):
    curve = np.array([[0, 0, 450], [500, 100, 460], [1000, 1000, 500.0]])
    wps = curve[[0, 2]]
    raw = curve[[0, 2]]
    user = np.array([1000, 1000, 300.0])
    out = write_path_geojson(
        tmp_path / "path.geojson",
        ORIGIN,
        refined_amsl=curve,
        waypoints_amsl=wps,
        raw_amsl=raw,
        start_amsl=curve[0],
        goal_amsl=curve[-1],
        user_amsl=user,
        height_fn=flat,
        properties={"world": "w", "best_cost": float("inf")},
    )
    doc = json.loads(out.read_text())
    assert doc["type"] == "FeatureCollection"
    roles = [f["properties"]["role"] for f in doc["features"]]
    assert roles == ["refined_path", "raw_path", "waypoint", "waypoint", "start", "goal", "user"]
    line = doc["features"][0]
    assert line["geometry"]["type"] == "LineString"
    assert len(line["geometry"]["coordinates"]) == 3
    assert line["properties"]["alt_amsl_m"] == [450, 460, 500]
    assert line["properties"]["agl_m"] == [150, 160, 200]
    for pos, p in zip(line["geometry"]["coordinates"], curve, strict=True):
        assert len(pos) == 2  # [lon, lat]; AMSL lives in the properties
        lat, lon, _ = pymap3d.enu2geodetic(p[0], p[1], 0.0, 47.0, 8.0, 400.0)
        assert pos == pytest.approx([lon, lat], abs=1e-7)
    u = doc["features"][-1]
    assert u["geometry"]["type"] == "Point"
    assert u["properties"]["alt_amsl_m"] == 300.0 and u["properties"]["agl_m"] == 0.0
    assert doc["companion"]["world"] == "w"
    assert doc["companion"]["best_cost"] is None  # strict JSON, no Infinity


def test_minimal_collection_without_terrain():
    doc = path_feature_collection(ORIGIN, refined_amsl=[[0, 0, 1.0], [1, 1, 2.0]])
    assert len(doc["features"]) == 1
    assert "agl_m" not in doc["features"][0]["properties"]
    json.dumps(doc, allow_nan=False)
