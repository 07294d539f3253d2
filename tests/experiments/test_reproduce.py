"""`tcawrist reproduce --quick`: every table with finite numbers (slow: ~2 min)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tcawrist.cli.main import app

TABLES = ["Parameter audit", "Model validation EXP#1–#4", "Workspace", "Bandwidth",
          "Trajectory tracking, no load", "Average NMPC-over-PID improvement",
          "Miniaturized wrist", "Comparison against other designs"]


def _finite(v: object) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


@pytest.mark.slow
def test_reproduce_quick(tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(tmp_path), "--jobs", "2"])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "report.md").read_text()
    for title in TABLES:
        assert title in md, title
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["wall_time_s"] < 300
    for name in ("no load", "under load", "airflow"):
        assert all(_finite(v) for v in res[f"improvement_{name}"]), name
    for row in res["validation"]["rows"]:
        assert _finite(row["theta_rmse"]) and _finite(row["phi_rmse"])
    for key, run in res["tracking"].items():
        assert all(_finite(v) for v in run["metrics"].values()), key
        assert run["T_max"] <= 150.0 + 1e-6
    assert len(list((tmp_path / "logs").glob("*.csv"))) >= 30
    for fig in ("sinmodelval", "workspace", "track_second_top", "windbarchart", "mini_top"):
        assert (tmp_path / "figures" / f"{fig}.png").stat().st_size > 10_000
