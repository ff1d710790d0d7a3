"""Third-party clients against the simulator: native MAVSDK 4 (telemetry, mission_raw upload and
download, takeoff and an offboard velocity segment on PX4) and pymavlink's own mission tools
(``mavutil`` + ``mavwp.MAVWPLoader``) reading back a mission uploaded to the ArduPilot
personality over TCP.

Each test runs at a moderate speedup: the third-party tools keep their own wall-clock timeouts.
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M
from simvehicle_harness import HOME

from companion.clock import ScaledClock
from companion.sim.vehicle import SimulatorServer, VehicleSim

try:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    MAVSDK_ERROR = ""
except Exception as exc:  # pragma: no cover - depends on the wheel / libcmavsdk.so
    MAVSDK_ERROR = f"mavsdk native binding unusable: {type(exc).__name__}: {exc}"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _first_position(telemetry):  # type: ignore[no-untyped-def]
    """First position with a fix from MAVSDK's telemetry stream."""
    async for pos in telemetry.subscribe_position():
        if math.isfinite(pos.latitude_deg):
            return pos
    return None


def _items_mavsdk(n: int = 4) -> list:
    lat, lon = round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7)
    return [
        MissionItem(i, 6, 16, 1 if i == 0 else 0, 1, 0.0, 2.0, 0.0, math.nan,
                    lat + 400 * i, lon + 300 * i, 20.0 + i, 0)
        for i in range(n)
    ]  # fmt: skip


@pytest.mark.skipif(bool(MAVSDK_ERROR), reason=MAVSDK_ERROR or "ok")
async def test_mavsdk_telemetry_mission_raw_and_offboard_on_px4() -> None:
    port = _free_udp_port()
    vehicle = VehicleSim("px4", HOME, ScaledClock(2.0))
    async with SimulatorServer(vehicle, f"udpout:127.0.0.1:{port}") as server:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(server.client_url("mavsdk"))
            system = await mavsdk.first_autopilot(10.0)
            assert system is not None
            telemetry = TelemetryAsync(system)

            pos = await asyncio.wait_for(_first_position(telemetry), 10)
            assert abs(pos.latitude_deg - HOME.lat_deg) < 1e-6
            assert abs(pos.absolute_altitude_m - HOME.alt_amsl_m) < 0.1
            assert not await telemetry.armed()

            mission_raw = MissionRawAsync(system)
            items = _items_mavsdk()
            await asyncio.wait_for(mission_raw.upload_mission(items), 20)
            stored = vehicle.state.mission
            assert [(i.x, i.y, i.z) for i in stored] == [(i.x, i.y, i.z) for i in items]
            back = await asyncio.wait_for(mission_raw.download_mission(), 20)
            assert [(i.seq, i.x, i.y, i.z, i.command) for i in back] == [
                (i.seq, i.x, i.y, i.z, i.command) for i in items
            ]

            action = ActionAsync(system)
            await asyncio.wait_for(action.arm(), 10)
            assert vehicle.state.armed
            await asyncio.wait_for(action.set_takeoff_altitude(10.0), 10)
            assert vehicle.params["MIS_TAKEOFF_ALT"] == pytest.approx(10.0)
            await asyncio.wait_for(action.takeoff(), 10)
            deadline = time.monotonic() + 20
            while vehicle.state.rel_alt_m < 9.0 and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            assert vehicle.state.rel_alt_m > 9.0

            offboard = OffboardAsync(system)
            await offboard.set_velocity_ned(VelocityNedYaw(2.0, 1.0, 0.0, 0.0))
            await asyncio.wait_for(offboard.start(), 10)
            assert vehicle.state.mode == "OFFBOARD"
            start = vehicle.state.position_ned_m.copy()
            await asyncio.sleep(2.5)  # 5 s simulated
            s = vehicle.state
            assert s.mode == "OFFBOARD"
            assert abs(s.velocity_ned_m_s[0] - 2.0) < 0.1 and abs(s.velocity_ned_m_s[1] - 1.0) < 0.1
            assert s.position_ned_m[0] - start[0] > 6.0
            await asyncio.wait_for(offboard.stop(), 10)
            assert vehicle.state.mode == "AUTO.LOITER"


def _mavutil_read_mission(url: str, timeout_s: float = 20.0) -> list:
    """Blocking pymavlink mission download with mavwp.MAVWPLoader (run in a thread)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil, mavwp

    master = mavutil.mavlink_connection(url, source_system=250, dialect="ardupilotmega")
    try:
        hb = master.wait_heartbeat(timeout=timeout_s)
        assert hb is not None, "no heartbeat"
        loader = mavwp.MAVWPLoader(target_system=master.target_system)
        master.waypoint_request_list_send()
        deadline = time.monotonic() + timeout_s
        count = None
        while time.monotonic() < deadline:
            m = master.recv_match(type=["MISSION_COUNT", "MISSION_ITEM"], blocking=True, timeout=1)
            if m is None:
                if count is None:
                    master.waypoint_request_list_send()
                else:
                    master.waypoint_request_send(loader.count())
                continue
            if m.get_type() == "MISSION_COUNT":
                count = m.count
                if count == 0:
                    break
                master.waypoint_request_send(0)
            elif count is not None and m.seq == loader.count():
                loader.add(m)
                if loader.count() == count:
                    break
                master.waypoint_request_send(loader.count())
        master.mav.mission_ack_send(master.target_system, master.target_component, 0)
        return [loader.wp(i) for i in range(loader.count())]
    finally:
        master.close()


async def test_pymavlink_mavwp_reads_back_uploaded_ardupilot_mission(tmp_path: Path) -> None:
    vehicle = VehicleSim("ardupilot", HOME, ScaledClock(2.0))
    async with SimulatorServer(vehicle, "tcpin:127.0.0.1:0") as server:
        # Upload with pymavlink's MAVWPLoader file format via a raw client in this loop.
        from pymavlink import mavwp

        lat, lon = HOME.lat_deg, HOME.lon_deg
        loader = mavwp.MAVWPLoader()
        for seq, (dn, de, alt) in enumerate([(0, 0, 0), (0.0005, 0, 30), (0.0005, 0.0005, 30)]):
            frame = 0 if seq == 0 else 3
            loader.add(M.MAVLink_mission_item_message(
                1, 1, seq, frame, 16, 0, 1, 0, 0, 0, 0, lat + dn, lon + de, alt
            ))  # fmt: skip
        path = tmp_path / "plan.waypoints"
        loader.save(str(path))
        reloaded = mavwp.MAVWPLoader()
        reloaded.load(str(path))
        from simvehicle_harness import UdpClient

        client = await UdpClient().connect_tcp(server.port)
        client.send(M.MAVLink_mission_count_message(1, 1, reloaded.count(), 0))
        while True:
            m = await client.recv(("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"), 10)
            if m.get_type() == "MISSION_ACK":
                assert m.type == 0
                break
            item = reloaded.wp(m.seq)
            item.target_system, item.target_component = 1, 1
            client.send(item)
        await client.close()
        got = await asyncio.to_thread(_mavutil_read_mission, server.client_url())
        assert len(got) == 3
        assert abs(got[0].x - HOME.lat_deg) < 1e-5 and abs(got[0].z - HOME.alt_amsl_m) < 0.01
        for a, b in zip([reloaded.wp(i) for i in (1, 2)], got[1:], strict=True):
            assert abs(a.x - b.x) < 1e-5 and abs(a.y - b.y) < 1e-5 and abs(a.z - b.z) < 0.01


@pytest.mark.skipif(bool(MAVSDK_ERROR), reason=MAVSDK_ERROR or "ok")
async def test_mavsdk_mission_raw_home_at_zero_and_takeoff_on_ardupilot() -> None:
    vehicle = VehicleSim("ardupilot", HOME, ScaledClock(2.0))
    async with SimulatorServer(vehicle, "tcpin:127.0.0.1:0") as server:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(server.client_url("mavsdk"))
            system = await mavsdk.first_autopilot(10.0)
            assert system is not None
            telemetry = TelemetryAsync(system)
            # ArduPilot streams nothing unasked: MAVSDK must set the rate (as on real SITL).
            await asyncio.wait_for(telemetry.set_rate_position(5.0), 10)

            pos = await asyncio.wait_for(_first_position(telemetry), 10)
            assert abs(pos.longitude_deg - HOME.lon_deg) < 1e-6
            lat, lon = round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7)
            items = [MissionItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, lat, lon, 0.0, 0)] + [
                MissionItem(i, 3, 16, 0, 1, 0.0, 2.0, 0.0, 0.0, lat + 500 * i, lon, 20.0, 0)
                for i in range(1, 4)
            ]
            mission_raw = MissionRawAsync(system)
            await asyncio.wait_for(mission_raw.upload_mission(items), 20)
            back = await asyncio.wait_for(mission_raw.download_mission(), 20)
            assert len(back) == 4
            assert (back[0].x, back[0].y) == (lat, lon) and abs(back[0].z - HOME.alt_amsl_m) < 0.01
            assert [(b.x, b.z) for b in back[1:]] == [(i.x, i.z) for i in items[1:]]
            action = ActionAsync(system)
            await asyncio.wait_for(action.arm(), 10)
            await asyncio.wait_for(action.set_takeoff_altitude(8.0), 10)
            await asyncio.wait_for(action.takeoff(), 10)  # MAVSDK switches to GUIDED first
            deadline = time.monotonic() + 20
            while vehicle.state.rel_alt_m < 7.5 and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            assert vehicle.state.mode == "GUIDED" and vehicle.state.rel_alt_m >= 7.5
