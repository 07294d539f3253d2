"""`tcawrist audit --fans`: the fan-limited bound beside the passive one, and its errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

import tcawrist.analysis.audit as audit_mod
import tcawrist.analysis.fans as fans_mod
from tcawrist import params
from tcawrist.analysis.audit import AuditReport
from tcawrist.analysis.fans import FanBoundReport
from tcawrist.cli.main import app

runner = CliRunner()


@pytest.fixture()
def fake_lps(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """The audit and the fan bound replaced by recorders (the LPs cost seconds): what the
    command passes them and writes from them is checked, not the LPs (tested in
    tests/analysis)."""
    calls: list[dict] = []

    def audit(p, circle_theta_deg=15.0, **_):  # noqa: ANN001, ANN003, ANN202
        return AuditReport(p.name, 18.0, 7.2, 150.0, 125.0, 61.0, 52.0, 5.9, circle_theta_deg,
                           0.05, 0.2 * circle_theta_deg, 0.0661, {"c": True})

    def fan_bound(p, max_gain=None, circle_theta_deg=15.0, target_Hz=0.12,  # noqa: ANN001, ANN202
                  passive_limit_Hz=None, **_):  # noqa: ANN003
        calls.append({"name": p.name, "max_gain": max_gain, "theta": circle_theta_deg,
                      "target": target_Hz, "passive": passive_limit_Hz})
        return FanBoundReport(p.name, circle_theta_deg, 0.2 * circle_theta_deg, max_gain,
                              passive_limit_Hz, 0.0661 * (1 + max_gain), 0.178, math.nan,
                              math.nan)

    monkeypatch.setattr(audit_mod, "audit", audit)
    monkeypatch.setattr(fans_mod, "fan_bound", fan_bound)
    return calls


def test_fan_gain_reaches_the_bound_and_the_json(tmp_path: Path, fake_lps: list[dict]) -> None:
    js = tmp_path / "a.json"
    r = runner.invoke(app, ["audit", "calibrated", "--fan-gain", "0.9", "--circle-theta", "12",
                            "--json", str(js)])
    assert r.exit_code == 0, r.output
    # the gain and the circle reach the bound; the audit's passive limit is reused
    assert fake_lps == [{"name": "calibrated", "max_gain": 0.9, "theta": 12.0, "target": None,
                         "passive": 0.0661}]
    doc = json.loads(js.read_text())
    assert doc["circle_frequency_limit_within_Hz"] == 0.0661  # the audit's keys stay
    fans = doc["fans"]
    assert fans["max_gain"] == 0.9 and fans["gain_source"] == "--fan-gain"
    assert fans["reach_unchanged"] is True
    assert fans["passive_limit_within_Hz"] == 0.0661
    assert fans["fan_limit_within_Hz"] == pytest.approx(0.0661 * 1.9)
    assert fans["ratio_to_passive"] == pytest.approx(1.9)
    assert "1.90x passive" in r.output and "unchanged" in r.output


def test_fans_use_the_sets_fan_section(tmp_path: Path, fake_lps: list[dict]) -> None:
    p = params.load("calibrated").replace(fan=params.FanParams(max_gain=1.3))
    f = tmp_path / "cal_fans.toml"
    f.write_text(params.to_toml(p.replace(name="cal_fans")))
    r = runner.invoke(app, ["audit", str(f), "--fans", "--json", str(tmp_path / "o.json")])
    assert r.exit_code == 0, r.output
    assert fake_lps[0]["max_gain"] == 1.3
    doc = json.loads((tmp_path / "o.json").read_text())
    assert doc["fans"]["gain_source"] == "[fan] max_gain of 'cal_fans'"
    # --fan-gain overrides the section
    r = runner.invoke(app, ["audit", str(f), "--fan-gain", "0.2"])
    assert r.exit_code == 0, r.output
    assert fake_lps[1]["max_gain"] == 0.2


def test_without_fans_the_audit_is_unchanged(tmp_path: Path, fake_lps: list[dict]) -> None:
    r = runner.invoke(app, ["audit", "calibrated", "--json", str(tmp_path / "a.json")])
    assert r.exit_code == 0, r.output
    assert fake_lps == [] and "fans" not in json.loads((tmp_path / "a.json").read_text())
    assert "with fans" not in r.output


@pytest.mark.parametrize(("argv", "needles"), [
    (["--fans"], ("--fans", "no [fan] section", "--fan-gain")),
    (["--fan-gain", "-0.5"], ("--fan-gain", "[0, 20]")),
    (["--fan-gain", "21"], ("--fan-gain", "[0, 20]")),
    (["--fan-gain", "nan"], ("--fan-gain", "finite")),
    (["--fan-gain", "inf"], ("--fan-gain", "finite")),
    (["--fan-gain", "abc"], ("--fan-gain",)),
])
def test_fan_errors_are_one_line_and_write_nothing(tmp_path: Path, fake_lps: list[dict],
                                                  argv: list[str], needles: tuple,
                                                  one_line_error) -> None:
    js = tmp_path / "a.json"
    r = runner.invoke(app, ["audit", "calibrated", *argv, "--json", str(js)])
    one_line_error(r, *needles)
    assert not js.exists() and fake_lps == []
    assert list(tmp_path.iterdir()) == []


def test_existing_json_is_refused_before_the_audit(tmp_path: Path, fake_lps: list[dict],
                                                   one_line_error) -> None:
    js = tmp_path / "a.json"
    js.write_text("{}")
    r = runner.invoke(app, ["audit", "calibrated", "--fan-gain", "0.7", "--json", str(js)])
    one_line_error(r, "exists", "--overwrite")
    assert js.read_text() == "{}" and fake_lps == []


@pytest.mark.slow
def test_calibrated_fan_bound_end_to_end(tmp_path: Path) -> None:
    """The real LPs: 0.066 Hz passive, 0.111 Hz with g_max = 0.7 (docs/fans.md)."""
    js = tmp_path / "a.json"
    r = runner.invoke(app, ["audit", "calibrated", "--fan-gain", "0.7", "--json", str(js)])
    assert r.exit_code == 0, r.output
    doc = json.loads(js.read_text())
    fans = doc["fans"]
    assert fans["passive_limit_within_Hz"] == doc["circle_frequency_limit_within_Hz"]
    assert fans["passive_limit_within_Hz"] == pytest.approx(0.0661, abs=5e-4)
    assert fans["fan_limit_within_Hz"] == pytest.approx(0.1114, abs=1e-3)
    assert fans["passive_limit_within_Hz"] < fans["fan_limit_within_Hz"] \
        <= fans["limit_instant_cooling_Hz"]
    assert doc["reach_full_circle_deg"] == pytest.approx(52.07, abs=0.01)  # reach unchanged
