"""End-to-end link fixtures: the built-in vehicle simulator in-process, or a real SITL.

By default :func:`sitl` starts :class:`companion.sim.vehicle.vehicle.VehicleSim` behind a
:class:`companion.sim.vehicle.server.SimulatorServer` on a free 127.0.0.1 UDP port, once per
personality (PX4, ArduPilot), with a :class:`ScaledClock` at ``COMPANION_SITL_SPEEDUP``
(default 10) shared by simulator and client. With ``COMPANION_SITL_URL`` (and
``COMPANION_SITL_AUTOPILOT=px4|ardupilot``) set, the same tests run against that autopilot at
speedup 1 instead; see docs/sitl.md.
"""

from __future__ import annotations

import os
from collections.abc import AsyncIterator

import pytest
from sitl_support import HOME, Sitl

from companion.clock import ScaledClock


def _real() -> tuple[str, str] | None:
    url = os.environ.get("COMPANION_SITL_URL")
    if not url:
        return None
    ap = os.environ.get("COMPANION_SITL_AUTOPILOT", "px4").lower()
    if ap not in ("px4", "ardupilot"):
        raise pytest.UsageError("COMPANION_SITL_AUTOPILOT must be px4 or ardupilot")
    return url, ap


def _personalities() -> list[str]:
    real = _real()
    return [real[1]] if real else ["px4", "ardupilot"]


@pytest.fixture(params=_personalities())
async def sitl(request: pytest.FixtureRequest) -> AsyncIterator[Sitl]:
    """Yields a :class:`Sitl` (iterable as ``(url, autopilot, clock)``)."""
    real = _real()
    if real is not None:
        yield Sitl(real[0], real[1], ScaledClock(1.0), builtin=False)
        return
    from companion.sim.vehicle.server import SimulatorServer
    from companion.sim.vehicle.vehicle import VehicleSim

    speedup = float(os.environ.get("COMPANION_SITL_SPEEDUP", "10"))
    clock = ScaledClock(speedup)
    vehicle = VehicleSim(request.param, HOME, clock)
    async with SimulatorServer(vehicle, "udpin:127.0.0.1:0") as server:
        yield Sitl(server.client_url("mavsdk"), request.param, clock, builtin=True, sim=vehicle)
