"""One clock for the simulator, the sensors and the service.

The built-in vehicle simulator can run faster than real time (``--speedup K``, like
ArduPilot SITL's ``--speedup``). Every timer of our own link and service code must then read
the same scaled clock, or timeouts (heartbeat loss, offboard loss, mission retries) would fire
K times too late. Code that waits or timestamps takes a :class:`Clock`; the default is
:class:`ScaledClock` with speedup 1, which is real time.

``now_s()`` is simulated seconds since the clock started (monotonic); ``sleep(dt_s)`` sleeps
``dt_s`` simulated seconds; ``wall_s(t_s)`` converts back to wall-clock seconds.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "ScaledClock", "REAL_TIME"]


@runtime_checkable
class Clock(Protocol):
    """Monotonic simulated time and sleeping in simulated seconds."""

    @property
    def speedup(self) -> float: ...

    def now_s(self) -> float: ...

    async def sleep(self, dt_s: float) -> None: ...

    def to_wall_s(self, dt_s: float) -> float: ...


class ScaledClock:
    """Simulated time running ``speedup`` times faster than ``time.monotonic``."""

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self._speedup = float(speedup)
        self._t0_wall = time.monotonic()
        self._t0_utc = time.time()

    @property
    def speedup(self) -> float:
        return self._speedup

    def now_s(self) -> float:
        return (time.monotonic() - self._t0_wall) * self._speedup

    def to_wall_s(self, dt_s: float) -> float:
        return dt_s / self._speedup

    def utc_s(self) -> float:
        """UTC epoch seconds on this clock: the start time plus elapsed simulated time.

        Message time stamps (``ts``) use this, so freshness checks agree with the simulated
        world under ``--speedup``; at speedup 1 it tracks ``time.time()``.
        """
        return self._t0_utc + self.now_s()

    async def sleep(self, dt_s: float) -> None:
        await asyncio.sleep(max(0.0, dt_s) / self._speedup)

    def __repr__(self) -> str:
        return f"ScaledClock(speedup={self._speedup:g})"


REAL_TIME: Clock = ScaledClock(1.0)
"""Shared real-time clock (speedup 1)."""
