"""QGroundControl .plan export: structure and round trip through read_qgc_plan + pymap3d."""

from __future__ import annotations

import json

import numpy as np
import pymap3d
import pytest

from companion.errors import CompanionError
from companion.export.qgc_plan import build_qgc_plan, read_qgc_plan, write_qgc_plan
from companion.geo.frames import GeoOrigin

ORIGIN = GeoOrigin(47.397742, 8.5455939, 488.0)
WPS = np.array(
    [[10.0, 20.0, 650.0], [800.0, 300.0, 700.0], [1500.0, 1800.0, 720.5], [3000.0, 2500.0, 690.0]]
)
HOME = np.array([10.0, 20.0, 500.0])


def test_structure_px4_rtl(tmp_path):
    path = write_qgc_plan(tmp_path / "mission.plan", WPS, ORIGIN, home_amsl=HOME)
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    assert doc["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert doc["rallyPoints"] == {"points": [], "version": 2}
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == 12 and m["vehicleType"] == 2
    assert m["globalPlanAltitudeMode"] == 2
    # planner frame: horizontal position from the tangent plane at the origin's altitude
    lat, lon, _ = pymap3d.enu2geodetic(10.0, 20.0, 0.0, *vars_origin())
    assert m["plannedHomePosition"] == pytest.approx([lat, lon, 500.0])
    items = m["items"]
    assert [i["command"] for i in items] == [22, 16, 16, 16, 20]
    assert [i["doJumpId"] for i in items] == [1, 2, 3, 4, 5]
    for it in items[:-1]:
        assert it["type"] == "SimpleItem" and it["frame"] == 0 and it["AltitudeMode"] == 2
        assert len(it["params"]) == 7 and it["params"][3] is None
        assert it["Altitude"] == it["params"][6]
        assert it["autoContinue"] is True
    assert [i["params"][6] for i in items[:-1]] == list(WPS[:, 2])
    assert items[-1]["frame"] == 2 and items[-1]["params"] == [0] * 7


def vars_origin():
    return ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_amsl_m


def test_ardupilot_and_land(tmp_path):
    doc = build_qgc_plan(
        WPS, ORIGIN, home_amsl=HOME, firmware="ardupilot", finish="land", land_ground_amsl_m=480
    )
    assert doc["mission"]["firmwareType"] == 3
    land = doc["mission"]["items"][-1]
    assert land["command"] == 21 and land["frame"] == 0 and land["params"][6] == 480
    assert land["params"][4:6] == doc["mission"]["items"][-2]["params"][4:6]
    doc2 = build_qgc_plan(WPS, ORIGIN, home_amsl=HOME, finish="land")
    assert doc2["mission"]["items"][-1]["frame"] == 3
    with pytest.raises(CompanionError):
        build_qgc_plan(WPS, ORIGIN, home_amsl=HOME, firmware="inav")  # type: ignore[arg-type]


def test_round_trip_through_reader_and_pymap3d(tmp_path):
    path = write_qgc_plan(tmp_path / "m.plan", WPS, ORIGIN, home_amsl=HOME, firmware="ardupilot")
    plan = read_qgc_plan(path)
    assert plan.firmware_type == 3 and plan.vehicle_type == 2
    assert [i.command for i in plan.items] == [22, 16, 16, 16, 20]
    assert plan.frames == (0, 0, 0, 0)
    e, n, _ = pymap3d.geodetic2enu(
        plan.waypoints_lla[:, 0], plan.waypoints_lla[:, 1], ORIGIN.alt_amsl_m, *vars_origin()
    )
    np.testing.assert_allclose(np.column_stack([e, n]), WPS[:, :2], atol=1e-3)
    np.testing.assert_allclose(plan.waypoints_lla[:, 2], WPS[:, 2], atol=1e-3)
    np.testing.assert_allclose(plan.waypoints_enu_amsl(ORIGIN), WPS, atol=1e-3)


def test_reader_rejects_bad_files(tmp_path):
    bad = tmp_path / "bad.plan"
    bad.write_text("{not json")
    with pytest.raises(CompanionError, match="bad.plan"):
        read_qgc_plan(bad)
    bad.write_text(json.dumps({"fileType": "Plan", "mission": {}}))
    with pytest.raises(CompanionError, match="malformed"):
        read_qgc_plan(bad)
