"""Fixtures for the MAVLink link tests: a fake autopilot on loopback UDP and a fast clock."""

from __future__ import annotations

import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from fake_autopilot import FakeAutopilot  # noqa: E402

from companion.clock import ScaledClock  # noqa: E402


@pytest.fixture
def clock() -> ScaledClock:
    return ScaledClock(10.0)


@pytest.fixture(params=["px4", "ardupilot"])
async def fake(request: pytest.FixtureRequest, clock: ScaledClock) -> AsyncIterator[FakeAutopilot]:
    fa = FakeAutopilot(clock, request.param)
    fa.port = await fa.start()  # type: ignore[attr-defined]
    yield fa
    await fa.close()
