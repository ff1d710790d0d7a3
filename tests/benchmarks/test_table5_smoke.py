"""benchmarks/table5.py runs end to end on a tiny n (imported from its path)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / name)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_table5_tiny_run(tmp_path: Path) -> None:
    bench = _load("table5.py")
    out = tmp_path / "t5.json"
    md = tmp_path / "t5.md"
    rc = bench.main(
        [
            "--out",
            str(out),
            "--n",
            "2",
            "--scenarios",
            "1",
            "--methods",
            "straight,cavf,ecavf",
            "--workers",
            "1",
            "--dt",
            "0.02",
            "--md",
            str(md),
            "--quiet",
        ]
    )
    assert rc == 0
    rep = json.loads(out.read_text())
    assert rep["n"] == 2 and rep["scenarios"] == [1]
    for m in ("straight", "cavf", "ecavf"):
        cell = rep["results"][m]["1"]
        assert cell["n"] == 2
        assert 0 <= cell["successes"] <= 2
        lo, hi = cell["wilson95"]
        assert 0.0 <= lo <= cell["success_rate"] <= hi <= 1.0
        assert cell["successes"] + sum(cell["failures"].values()) == 2
    assert "cavf vs ecavf" in rep["mcnemar"]
    assert rep["params"]["vehicle"]["a_max_m_s2"] == 10.0
    assert "machine" in rep and rep["params_sha256"]
    assert "Scenario 1" in md.read_text()


def test_wilson_and_mcnemar() -> None:
    bench = _load("table5.py")
    lo, hi = bench.wilson(93, 100)
    assert lo == pytest.approx(0.863, abs=1e-3) and hi == pytest.approx(0.966, abs=1e-3)
    assert bench.wilson(100, 100)[0] == pytest.approx(0.963, abs=1e-3)
    t = bench.mcnemar_exact([True, False, False, True], [True, True, True, True])
    assert t["b_only"] == 2 and t["a_only"] == 0 and t["p_value"] == pytest.approx(0.5)


def test_bad_method_is_rejected(tmp_path: Path) -> None:
    bench = _load("table5.py")
    assert bench.main(["--out", str(tmp_path / "x.json"), "--methods", "nope", "--quiet"]) == 2
