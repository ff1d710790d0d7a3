"""build_problem: bounds of each encoding/initialisation and the SearchProblem contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.errors import CompanionError
from companion.planning.problem import SearchProblem
from companion.planning.problem_builder import PathProblem, build_problem
from companion.world.model import load_world


@pytest.fixture(scope="module")
def spso_world():
    return load_world("spso-christmas")


@pytest.fixture(scope="module")
def paper_world():
    return load_world("paper-4km")


def test_reference_bounds(spso_world):
    pb = build_problem(spso_world, "reference", encoding="spherical")
    assert isinstance(pb, PathProblem)
    sp: SearchProblem = pb  # static (mypy) check of the protocol
    for attr in ("lo", "hi", "vel_max", "init_lo", "init_hi", "dims", "n_nodes"):
        assert hasattr(sp, attr)
    assert callable(sp.objective) and isinstance(sp.component_major, bool)
    assert pb.dims == ("r", "psi", "phi") and pb.n_nodes == 10 and pb.component_major
    assert pb.lo.shape == (30,) and pb.profile == "spso"
    assert pb.hi[0] == pytest.approx(184.39088914585776, rel=1e-15)
    assert pb.vel_max[0] == pytest.approx(92.19544457292888, rel=1e-15)
    assert pb.lo[10] == -math.pi / 4 and pb.hi[19] == math.pi / 4
    assert pb.lo[20] == pytest.approx(0.07677189126977813, rel=1e-15)
    assert pb.hi[29] == pytest.approx(1.6475682180646747, rel=1e-15)
    assert pb.vel_max[20] == pytest.approx(math.pi / 4)
    np.testing.assert_array_equal(pb.init_lo, pb.lo)
    np.testing.assert_array_equal(pb.init_hi, pb.hi)


def test_cartesian_bounds(spso_world):
    pb = build_problem(spso_world, "reference", encoding="cartesian")
    assert pb.dims == ("x", "y", "z") and not pb.component_major
    np.testing.assert_array_equal(pb.lo[:3], [1, 1, 100])
    np.testing.assert_array_equal(pb.hi[-3:], [1045, 879, 200])
    np.testing.assert_array_equal(pb.vel_max, 0.5 * (pb.hi - pb.lo))
    x = np.array([[300, 300, 150] * 10], float)
    nodes = pb.decode(x)
    assert nodes.shape == (1, 10, 3)
    np.testing.assert_array_equal(pb.encode(nodes), x)


def test_aspso_init_bounds(paper_world):
    w = paper_world
    pb = build_problem(w, "table2-4", init="aspso")
    n = pb.n_nodes
    assert n == 4
    s = w.agl_to_amsl(pb.start_agl)
    g = w.agl_to_amsl(pb.goal_agl)
    d = float(np.linalg.norm(g - s))
    h = abs(g[2] - s[2])
    r_max = 2 * d / n
    assert pb.hi[0] == pytest.approx(r_max) and pb.init_hi[0] == pytest.approx(r_max)
    psi = min(max(math.atan(2 * h / r_max), w.encoding.psi_floor_rad), math.pi / 4)
    assert pb.init_hi[n] == pytest.approx(psi) and pb.init_lo[n] == pytest.approx(-psi)
    assert pb.hi[n] == pytest.approx(math.pi / 4)
    assert pb.lo[2 * n] == -math.pi and pb.hi[3 * n - 1] == math.pi
    assert pb.init_lo[2 * n] == -math.pi


def test_aspso_psi_floor_and_cap(spso_world):
    # flat start/goal pair in absolute height differs by 50 m -> atan(2h/r_max) small
    pb = build_problem(spso_world, "reference", init="aspso")
    n = pb.n_nodes
    assert pb.init_hi[n] >= spso_world.encoding.psi_floor_rad
    assert pb.init_hi[n] <= math.pi / 4


def test_objective_decode_terms_and_paths(spso_world):
    pb = build_problem(spso_world, "reference")
    rng = np.random.default_rng(2)
    x = pb.init_lo + (pb.init_hi - pb.init_lo) * rng.random((50, pb.dim))
    c = pb.objective(x)
    total, terms = pb.evaluate_terms(x)
    np.testing.assert_array_equal(c, total)
    assert set(terms) == {"J1", "J2", "J3", "J4"}
    assert pb.decode(x).shape == (50, 10, 3)
    fp = pb.full_path_agl(x[0])
    assert fp.shape == (12, 3)
    np.testing.assert_array_equal(fp[0], pb.start_agl)
    np.testing.assert_array_equal(fp[-1], pb.goal_agl)
    fa = pb.full_path_amsl(x[0])
    assert fa[0, 2] == pytest.approx(150 + 216.92612, abs=1e-5)
    assert fa[-1, 2] == pytest.approx(150 + 166.52745, abs=1e-5)


def test_encode_decode_inverse_spherical(paper_world):
    pb = build_problem(paper_world, "table4-1", init="aspso")
    nodes = np.array([[[1000, 1600, 150], [1800, 1900, 120], [2600, 2300, 160], [3000, 2400, 180]]])
    np.testing.assert_allclose(pb.decode(pb.encode(nodes)), nodes, atol=1e-9)


def test_profile_and_nodes_overrides(paper_world):
    pb = build_problem(paper_world, "table2-1", profile="spso", n_nodes=6, encoding="cartesian")
    assert pb.profile == "spso" and pb.n_nodes == 6 and pb.dim == 18


def test_bad_arguments(spso_world):
    with pytest.raises(CompanionError, match="no scenario"):
        build_problem(spso_world, "nope")
    with pytest.raises(CompanionError, match="unknown encoding"):
        build_problem(spso_world, "reference", encoding="polar")  # type: ignore[arg-type]
    with pytest.raises(CompanionError, match="unknown init"):
        build_problem(spso_world, "reference", init="x")  # type: ignore[arg-type]
    with pytest.raises(CompanionError, match="n_nodes"):
        build_problem(spso_world, "reference", n_nodes=0)
    with pytest.raises(CompanionError, match="unknown cost profile"):
        build_problem(spso_world, "reference", profile="fast")


@pytest.mark.parametrize("profile", ["paper", "paper-penalty", "spso"])
def test_objective_equals_full_evaluation(paper_world, profile):
    pb = build_problem(paper_world, "table2-1", init="aspso", profile=profile)
    rng = np.random.default_rng(4)
    x = pb.init_lo + (pb.init_hi - pb.init_lo) * rng.random((300, pb.dim))
    feasible = np.array([[644, 716, 147], [920, 1332, 156], [1070, 1568, 153], [1896, 1995, 142]])
    x[0] = pb.encode(feasible[None].astype(float))[0]
    full, _ = pb.evaluate_terms(x)
    np.testing.assert_array_equal(pb.objective(x), full)
    assert np.isfinite(full[0])
