"""Air-to-ground link budget, paper eqs. (2)-(4) with Table 1."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import packaged_params
from companion.world.link_budget import (
    LinkParams,
    channel_gain,
    elevation_rad,
    endpoint_above_user,
    load_link_params,
    los_probability,
    rate_along_path,
    user_rate_bps,
)


@pytest.fixture
def prm() -> LinkParams:
    return load_link_params()


def test_params_file_matches_table_1(prm):
    assert prm == LinkParams()
    assert prm.carrier_frequency_hz == 2e9
    assert prm.tx_power_dbm == 30 and prm.noise_psd_dbm_hz == -170
    assert prm.bandwidth_hz == 1e6 and prm.mu_los_db == 3 and prm.mu_nlos_db == 23
    assert (prm.b1, prm.b2, prm.zeta_deg) == (0.36, 0.21, 15.0)
    text = packaged_params("link.toml").read_text()
    for name in LinkParams.__struct_fields__:
        assert f"\n{name} =" in text


def test_los_probability_overhead_is_papers_0891(prm):
    p = float(los_probability(math.pi / 2, prm))
    assert p == pytest.approx(0.36 * (90 - 15) ** 0.21, rel=1e-12)
    assert round(p, 3) == 0.891
    theta = elevation_rad([10.0, -5.0, 200.0], [10.0, -5.0, 0.0], prm)
    assert float(los_probability(theta, prm)) == pytest.approx(p)


def test_los_probability_monotonic_and_clipped(prm):
    theta = np.radians(np.linspace(-90, 90, 721))
    p = los_probability(theta, prm)
    assert np.all(np.diff(p) >= 0)
    assert np.all((p >= 0) & (p <= 1))
    assert np.all(p[np.degrees(theta) <= prm.zeta_deg] == 0)
    assert not np.any(np.isnan(p))
    big = LinkParams(b1=2.0)
    assert float(los_probability(math.pi / 2, big)) == 1.0


def test_rate_magnitude_overhead(prm):
    # d = 200 m: K0 = (4 pi 2e9 / c)^2, mu = 0.891*2 + 0.109*199.5, SNR ~ 1.5e4 -> ~13.9 Mbit/s
    r = float(user_rate_bps([0.0, 0.0, 200.0], [0.0, 0.0, 0.0], prm))
    k0 = (4 * math.pi * 2e9 / 299792458.0) ** 2
    p_los = 0.36 * 75**0.21
    mu = p_los * 10**0.3 + (1 - p_los) * 10**2.3
    g = 1 / (k0 * 200.0**2 * mu)
    expect = 1e6 * math.log2(1 + 1.0 * g / (1e6 * 1e-20))
    assert r == pytest.approx(expect, rel=1e-9)
    assert 10e6 < r < 20e6
    assert float(channel_gain([0, 0, 200.0], [0, 0, 0.0], prm)) == pytest.approx(g)


def test_rate_decreases_with_horizontal_distance_and_is_vectorised(prm):
    x = np.linspace(0, 4000, 41)
    uav = np.column_stack([x, np.zeros_like(x), np.full_like(x, 300.0)])
    r = user_rate_bps(uav, np.array([0.0, 0.0, 100.0]), prm)
    assert r.shape == (41,)
    assert np.all(np.diff(r) < 0)
    assert np.all(r > 0)
    # UAV at the user's position stays finite thanks to the distance floor
    assert math.isfinite(float(user_rate_bps([1, 2, 3.0], [1, 2, 3.0], prm)))


def test_rate_along_path_and_endpoint(prm):
    user = np.array([1000.0, 500.0, 120.0])
    goal = endpoint_above_user(user[:2], user[2], prm)
    np.testing.assert_allclose(goal, [1000.0, 500.0, 320.0])
    path = np.array([[0.0, 0.0, 250.0], [600.0, 300.0, 300.0], goal])
    prof = rate_along_path(path, user, prm)
    assert prof.endpoint_rate_bps == pytest.approx(float(user_rate_bps(goal, user, prm)))
    assert prof.rate_bps[-1] == pytest.approx(prof.endpoint_rate_bps)
    assert prof.min_rate_bps <= prof.mean_rate_bps <= prof.endpoint_rate_bps
    assert np.all(np.diff(prof.s_m) <= prm.path_sample_step_m + 1e-9)
    s = prof.summary()
    assert set(s) >= {"endpoint_rate_bps", "min_rate_bps", "mean_rate_bps"}
