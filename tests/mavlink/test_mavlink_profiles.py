"""Profiles: mode encoding both ways, checked against pymavlink's own tables."""

import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from companion.errors import LinkError  # noqa: E402
from companion.mavlink.profiles import (  # noqa: E402
    ARDUPILOT_PROFILE,
    PX4_PROFILE,
    profile_by_name,
    profile_for_autopilot,
)

PX4_EXPECTED = {
    "OFFBOARD": (6, 0),
    "AUTO.MISSION": (4, 4),
    "AUTO.LOITER": (4, 3),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
}
# pymavlink's interpret_px4_mode names
PX4_PYMAVLINK = {
    "OFFBOARD": "OFFBOARD",
    "AUTO.MISSION": "MISSION",
    "AUTO.LOITER": "LOITER",
    "AUTO.TAKEOFF": "TAKEOFF",
    "AUTO.RTL": "RTL",
    "AUTO.LAND": "LAND",
    "POSCTL": "POSCTL",
    "ALTCTL": "ALTCTL",
    "MANUAL": "MANUAL",
    "STABILIZED": "STABILIZED",
    "ACRO": "ACRO",
}


@pytest.mark.parametrize(("name", "main_sub"), PX4_EXPECTED.items())
def test_px4_set_mode_params(name: str, main_sub: tuple[int, int]) -> None:
    p1, p2, p3 = PX4_PROFILE.set_mode_params(name)
    assert int(p1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert (int(p2), int(p3)) == main_sub


def test_px4_custom_mode_values_from_reference() -> None:
    assert PX4_PROFILE.custom_mode("OFFBOARD") == 393216
    assert PX4_PROFILE.custom_mode("AUTO.MISSION") == 67371008
    assert PX4_PROFILE.custom_mode("AUTO.LOITER") == 50593792


@pytest.mark.parametrize(("ours", "theirs"), PX4_PYMAVLINK.items())
def test_px4_decode_matches_pymavlink(ours: str, theirs: str) -> None:
    cm = PX4_PROFILE.custom_mode(ours)
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert mavutil.interpret_px4_mode(base, cm) == theirs
    assert PX4_PROFILE.decode_mode(cm, base) == ours
    # and pymavlink's px4_map encodes the same (main, sub)
    _, main, sub = mavutil.px4_map[theirs]
    assert PX4_PROFILE.modes[ours] == (main, sub)


def test_px4_aliases() -> None:
    assert PX4_PROFILE.canonical_mode("mission") == "AUTO.MISSION"
    assert PX4_PROFILE.canonical_mode("HOLD") == "AUTO.LOITER"
    assert PX4_PROFILE.canonical_mode("rtl") == "AUTO.RTL"
    with pytest.raises(LinkError, match="unknown PX4 mode"):
        PX4_PROFILE.canonical_mode("GUIDED")


@pytest.mark.parametrize(("number", "name"), mavutil.mode_mapping_acm.items())
def test_ardupilot_matches_mode_mapping_acm(number: int, name: str) -> None:
    if name not in ARDUPILOT_PROFILE.modes:
        pytest.skip(f"{name} is not an ArduCopter 4.x mode in mode.h")
    assert ARDUPILOT_PROFILE.custom_mode(name) == number
    assert ARDUPILOT_PROFILE.decode_mode(number, 1) == name
    p1, p2, p3 = ARDUPILOT_PROFILE.set_mode_params(name)
    assert (p1, p2, p3) == (1.0, float(number), 0.0)


def test_ardupilot_required_numbers() -> None:
    for name, num in {"GUIDED": 4, "AUTO": 3, "LOITER": 5, "RTL": 6, "LAND": 9}.items():
        assert ARDUPILOT_PROFILE.custom_mode(name) == num


def test_decode_unknown_and_armed() -> None:
    assert PX4_PROFILE.decode_mode((4 << 16) | (77 << 24), 1).startswith("UNKNOWN")
    assert ARDUPILOT_PROFILE.decode_mode(99, 1).startswith("UNKNOWN")
    assert PX4_PROFILE.decode_mode(0, 0).startswith("UNKNOWN")
    assert PX4_PROFILE.is_armed(M.MAV_MODE_FLAG_SAFETY_ARMED | 1)
    assert not ARDUPILOT_PROFILE.is_armed(1)


def test_takeoff_semantics() -> None:
    px4 = PX4_PROFILE.takeoff(30.0, home_amsl_m=488.0)
    assert px4.required_mode is None and px4.params[6] == pytest.approx(518.0)
    assert math.isnan(px4.params[4]) and math.isnan(px4.params[5])
    with pytest.raises(LinkError, match="home"):
        PX4_PROFILE.takeoff(30.0, None)
    ap = ARDUPILOT_PROFILE.takeoff(30.0, home_amsl_m=488.0)
    assert ap.required_mode == "GUIDED" and ap.params[6] == 30.0


def test_mission_and_offboard_rules() -> None:
    assert not PX4_PROFILE.home_at_seq0 and ARDUPILOT_PROFILE.home_at_seq0
    with pytest.raises(LinkError, match="PX4 does not accept mission frame"):
        PX4_PROFILE.check_frame(M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
    ARDUPILOT_PROFILE.check_frame(M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
    assert PX4_PROFILE.stream_before_switch and not ARDUPILOT_PROFILE.stream_before_switch
    assert PX4_PROFILE.setpoint_loss_timeout_s == 1.0
    assert ARDUPILOT_PROFILE.setpoint_loss_timeout_s == 3.0
    assert ARDUPILOT_PROFILE.mission_start_from_ground
    assert PX4_PROFILE.default_mission_frame == 5
    assert ARDUPILOT_PROFILE.default_mission_frame == 6


def test_detection_from_heartbeat_field() -> None:
    assert profile_for_autopilot(M.MAV_AUTOPILOT_PX4) is PX4_PROFILE
    assert profile_for_autopilot(M.MAV_AUTOPILOT_ARDUPILOTMEGA) is ARDUPILOT_PROFILE
    with pytest.raises(LinkError, match="unsupported autopilot"):
        profile_for_autopilot(M.MAV_AUTOPILOT_GENERIC)
    assert profile_by_name("ArduPilot") is ARDUPILOT_PROFILE
    with pytest.raises(LinkError):
        profile_by_name("inav")
