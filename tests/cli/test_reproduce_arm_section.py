"""The reproduction's arm section: its rows and its perturbed-arm sweep reach results.json."""

from __future__ import annotations

import json

import pytest

from tcawrist.experiments import arm as arm_exp
from tcawrist.experiments.provenance import provenance_of


def _report() -> arm_exp.ArmReport:
    row = arm_exp.ArmReportRow("twin", "square", "nmpc", 0.3, 0.9, (0.1, 0.2, 0.3), 80.0,
                               1.0, 2.0, 0)
    sweep_rows = tuple(
        arm_exp.ArmSweepRow(s, c, rmse, 2 * rmse, 90.0, 0, 0, 0.01, (("rel.k.m1", 0.1),))
        for s in (0, 1) for c, rmse in (("pid-paper", 15.0), ("pid-tuned", 0.9),
                                        ("nmpc", 0.4)))
    sweep = arm_exp.ArmSweep(sweep_rows, 2, 13, 0.2, (0.0, 0.02), "square", 200.0, 20.0,
                             0.25)
    return arm_exp.ArmReport((row,), "arm3", 20.0, True, sweep)


def test_the_arm_section_writes_the_sweep_and_runs_it_with_the_jobs(tmp_path, monkeypatch):
    from tcawrist.cli import reproduce as cli_reproduce

    seen = {}

    def fake(**kw):
        seen.update(kw)
        return _report()

    monkeypatch.setattr(arm_exp, "arm_report", fake)
    (tmp_path / "report.md").write_text("# report\n")
    (tmp_path / "results.json").write_text(json.dumps({"format": 1}))
    cli_reproduce._arm_section(tmp_path, True, 3)
    assert seen == {"quick": True, "jobs": 3}
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["format"] == 1
    sweep = res["arm"]["sweep"]
    assert sweep["samples"] == 2 and len(sweep["rows"]) == 6
    assert sweep["rows"][2]["tip_rmse_mm"] == pytest.approx(0.4)
    # numbers are predicted, the draws' inputs are settings
    assert provenance_of("arm/sweep/rows/2/tip_rmse_mm").provenance.value == "predicted"
    assert provenance_of("arm/sweep/rows/2/errors/0/1") is None
    assert provenance_of("arm/sweep/samples") is None
    assert "Perturbed" in (tmp_path / "report.md").read_text() or \
        "perturbed" in (tmp_path / "report.md").read_text()
