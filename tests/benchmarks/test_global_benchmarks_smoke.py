"""The global-planner benchmarks run end to end on tiny settings and write valid JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "benchmarks"

CASES = {
    "spso_reference": [
        "--seeds", "2", "--population", "20", "--iterations", "3", "--async-seeds", "1",
    ],
    "table3": ["--seeds", "2", "--population", "30", "--scenarios", "table2-1,table2-4"],
    "convergence": ["--seeds", "2", "--population", "30", "--iterations", "3", "--grid", "5"],
    "speed": [
        "--runs", "1", "--repeats", "1", "--sizes", "50",
        "--spso-population", "20", "--spso-iterations", "2",
        "--aspso-population", "20", "--aspso-iterations", "2",
    ],
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(CASES))
def test_benchmark_runs(name: str, tmp_path: Path) -> None:
    pytest.importorskip("companion.planning.problem_builder")
    out = tmp_path / f"{name}.json"
    proc = subprocess.run(
        [sys.executable, str(BENCH / f"{name}.py"), "--out", str(out), *CASES[name]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["benchmark"] == name
    assert data["machine"]["cpu_count"] >= 1 and data["machine"]["numpy"]
    assert "command" in data
    if name == "convergence":
        assert data["partial"] is False
        assert set(data["curves"]["table4-1"]) == {"pso", "spso", "aspso"}
    if name == "table3":
        assert data["results"]["aspso"]["table2-1"]["T"]["n"] == 2
