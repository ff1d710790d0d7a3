"""Shared values of the end-to-end link tests (a module with a unique name: pytest imports
every ``conftest.py`` as the module ``conftest``, so tests cannot import from it)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.clock import ScaledClock
from companion.geo.frames import GeoOrigin

HOME = GeoOrigin(47.397742, 8.545594, 488.0)


@dataclass(frozen=True)
class Sitl:
    url: str
    autopilot: str  # "px4" | "ardupilot"
    clock: ScaledClock
    builtin: bool
    sim: object | None = None  # the VehicleSim when built-in

    def __iter__(self):  # type: ignore[no-untyped-def]
        """Unpacks as ``(url, autopilot, clock)``."""
        return iter((self.url, self.autopilot, self.clock))
