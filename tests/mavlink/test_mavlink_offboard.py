"""Offboard streamer: rate, mask/frame, watchdog (stale -> zero, then hold), PX4 stream-first."""

from __future__ import annotations

import statistics

from fake_autopilot import FakeAutopilot
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.clock import ScaledClock
from companion.mavlink.connection import MavLink
from companion.mavlink.offboard import OffboardStreamer, StreamerConfig


async def _link(fake: FakeAutopilot, clock: ScaledClock) -> MavLink:
    link = await MavLink(f"udpout://127.0.0.1:{fake.port}", clock=clock).open()
    await link.wait_heartbeat(5.0)
    return link


async def test_rate_mask_and_frame(fake: FakeAutopilot, clock: ScaledClock) -> None:
    link = await _link(fake, clock)
    try:
        s = OffboardStreamer(link, fake.profile, StreamerConfig(rate_hz=20.0, stale_after_s=10.0))
        s.set_velocity_ned(1.0, -2.0, 0.5)
        s.start()
        await clock.sleep(3.0)
        s.set_velocity_ned(1.0, -2.0, 0.5)
        await clock.sleep(2.0)
        await s.stop()
        periods = s.periods_s()
        assert 80 <= s.sent <= 110
        assert statistics.median(periods) == __import__("pytest").approx(0.05, rel=0.2)
        await clock.sleep(0.3)
        sp = [m for _, m in fake.setpoints]
        assert sp and all(
            m.type_mask == 3527 and m.coordinate_frame == M.MAV_FRAME_LOCAL_NED for m in sp
        )
        assert (sp[-1].vx, sp[-1].vy, sp[-1].vz) == (1.0, -2.0, 0.5)
    finally:
        await link.close()


async def test_watchdog_zero_then_hold(fake: FakeAutopilot, clock: ScaledClock) -> None:
    link = await _link(fake, clock)
    try:
        cfg = StreamerConfig(rate_hz=20.0, hold_after_s=1.0)
        s = OffboardStreamer(link, fake.profile, cfg)
        states: list[tuple[str, float]] = []
        s.on_state(lambda st: states.append((st, clock.now_s())))
        await s.engage()
        assert fake.mode == fake.profile.offboard_mode
        for _ in range(20):  # producer alive at 20 Hz
            s.set_velocity_ned(2.0, 0.0, 0.0)
            await clock.sleep(0.05)
        t_last = clock.now_s()
        await clock.sleep(0.5)
        stale = [t for st, t in states if st == "stale" and t >= t_last - 0.01]
        assert stale, states
        # reacts within 2 periods of staleness (+1 period of scheduling)
        assert stale[0] - t_last <= cfg.stale_s + 2 * cfg.period_s
        assert s.last_stale_reaction_s is not None and s.last_stale_reaction_s <= 2 * cfg.period_s
        sp_after = [m for t, m in fake.setpoints if t > stale[0] + 0.06]
        assert sp_after and all(
            (m.vx, m.vy, m.vz) == (0.0, 0.0, 0.0) for m in sp_after if m.type_mask == 3527
        )
        # a fresh setpoint resumes before the hold timeout
        s.set_velocity_ned(1.0, 0.0, 0.0)
        assert s.state == "streaming"
        await clock.sleep(2.0)
        holds = [t for st, t in states if st == "hold"]
        assert holds
        await clock.sleep(0.5)
        if fake.px4:
            assert fake.mode == "AUTO.LOITER"
        else:  # ArduPilot: GUIDED position hold (no LOCAL_POSITION_NED from the fake -> LOITER)
            assert fake.mode in ("GUIDED", "LOITER")
        await s.stop()
    finally:
        await link.close()


async def test_px4_streams_before_switch(clock: ScaledClock) -> None:
    fa = FakeAutopilot(clock, "px4")
    fa.port = await fa.start()  # type: ignore[attr-defined]
    link = await _link(fa, clock)
    try:
        s = OffboardStreamer(link, fa.profile)
        await s.engage()
        mode_cmd = next(c for c in fa.commands if c.command == M.MAV_CMD_DO_SET_MODE)
        t_cmd = next(t for t, m in [(0, c) for c in fa.commands] if m is mode_cmd)
        del t_cmd
        idx = fa.received.index(mode_cmd)
        before = [m for m in fa.received[:idx] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert len(before) >= fa.profile.min_setpoints_before_switch
        assert (int(mode_cmd.param2), int(mode_cmd.param3)) == (6, 0)
        await s.stop()
    finally:
        await link.close()
        await fa.close()
