"""`companion avoid` end to end (trace only) and its one-line user errors."""

from __future__ import annotations

import json
from pathlib import Path

from companion.cli import main


def test_avoid_writes_trace(tmp_path: Path) -> None:
    rc = main(
        [
            "avoid",
            "--scenario",
            "table5-1:0",
            "--method",
            "cavf",
            "--out",
            str(tmp_path),
            "--no-plots",
        ]
    )
    assert rc == 0
    doc = json.loads((tmp_path / "trace.json").read_text())
    assert doc["outcome"] in ("success", "collision", "timeout", "out_of_bounds")
    assert len(doc["p_m"]) == len(doc["t_s"]) == len(doc["speed_m_s"])
    assert len(doc["obstacle_tracks_m"]) == len(doc["obstacle_radii_m"])


def test_avoid_bad_input_is_one_line_error(tmp_path: Path, capsys) -> None:
    assert main(["avoid", "--scenario", "table5-7:1", "--out", str(tmp_path)]) == 2
    assert main(["avoid", "--method", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("companion: error:") for line in err)
