"""`tcawrist bandwidth`: the closed-loop search beside the physical limit, and its errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tcawrist import params
from tcawrist.cli.main import app
from tcawrist.experiments.fans import fan_variant, is_fan_kind
from tcawrist.experiments.scenario import ControllerKind
from tcawrist.experiments.tracking import bandwidth_trials_bound

runner = CliRunner()


@pytest.mark.parametrize(("argv", "needles"), [
    (["--amplitude", "0"], ("--amplitude", "(0, 60)")),
    (["--amplitude", "60"], ("--amplitude",)),
    (["--amplitude", "nan"], ("--amplitude",)),
    (["--tolerance", "0"], ("--tolerance",)),
    (["--amplitude", "5", "--tolerance", "6"], ("--tolerance", "--amplitude = 5")),
    (["--f-min", "0.0001"], ("--f-min", "[0.001, 1]")),
    (["--f-max", "2"], ("--f-max",)),
    (["--f-max", "inf"], ("--f-max",)),
    (["--f-min", "0.1", "--f-max", "0.05"], ("--f-min", "below --f-max")),
    (["--precision", "0.6"], ("--precision", "[0.005, 0.5]")),
    (["--precision", "0"], ("--precision",)),
    (["--fans", "--fan-gain", "-1"], ("--fan-gain", "[0, 20]")),
    (["--fan-gain", "nan"], ("--fan-gain", "finite")),
    (["--controller", "lqr"], ("--controller", "unknown")),
    (["--json", "x.txt"], ("--json", ".json")),
    (["--model", "nope"], ("--model",)),
    (["--plant", "nope"], ("--plant",)),
])
def test_bad_options_are_one_line_and_write_nothing(tmp_path: Path, argv: list[str],
                                                    needles: tuple,
                                                    monkeypatch: pytest.MonkeyPatch,
                                                    one_line_error) -> None:
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["bandwidth", *argv])
    one_line_error(r, *needles)
    assert list(tmp_path.iterdir()) == []


def test_fans_need_a_fan_section_or_a_gain(tmp_path: Path, one_line_error) -> None:
    r = runner.invoke(app, ["bandwidth", "--fans", "--controller", "pid-tuned",
                            "--json", str(tmp_path / "b.json")])
    one_line_error(r, "--fans", "no [fan] section", "--fan-gain")
    assert list(tmp_path.iterdir()) == []


def test_fan_variant_of_every_kind() -> None:
    """Every controller has a fan variant: itself if it drives fans, else one that does, of
    the same family."""
    for kind in ControllerKind:
        v = fan_variant(kind)
        if is_fan_kind(kind):
            assert v is kind
        else:
            assert is_fan_kind(v) and v.family == kind.family and v is not kind


def test_trial_bound_counts_the_bisection() -> None:
    """The progress total is the bisection's count: the first trial, then one per halving
    of the log-bracket."""
    for lo, hi, rel in ((0.005, 0.2, 0.05), (0.005, 0.2, 0.25), (0.001, 1.0, 0.01),
                        (0.02, 0.2, 0.5)):
        n, a, b = 1, lo, hi
        while b / a > 1 + rel:  # the worst case: every trial halves the bracket once
            a, b = math.sqrt(a * b), b
            n += 1
        assert bandwidth_trials_bound(lo, hi, rel) == n
    assert bandwidth_trials_bound(0.01, 0.0101, 0.05) == 1


def _search(tmp_path: Path, *extra: str) -> tuple[object, dict, list[str]]:
    js = tmp_path / "bw.json"
    argv = ["bandwidth", "--controller", "pid-paper", "--f-min", "0.02", "--f-max", "0.2",
            "--precision", "0.5", "--json", str(js), *extra]
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    return r, json.loads(js.read_text()), argv


def test_pid_search_json_and_no_overwrite(tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch, one_line_error) -> None:
    """A short real search (PID, coarse bracket; the LP replaced by a recorder, it is tested
    in tests/analysis): the JSON's frequency is the highest passing trial, every verdict
    follows the tolerance, the limit is the audit's for the same circle and tolerance, and
    the result is not replaced without --overwrite."""
    import tcawrist.analysis.audit as audit_mod

    calls = []

    def limit(model, theta, tol, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls.append((model.params.name, theta, tol))
        return 0.0661

    monkeypatch.setattr(audit_mod, "circle_frequency_limit_within", limit)
    r, doc, argv = _search(tmp_path)
    assert calls == [("calibrated", pytest.approx(math.radians(15)),
                      pytest.approx(math.radians(3)))]
    out = " ".join(r.output.split())
    assert "pid-paper" in out and "'calibrated'" in out and "calibrated+twin" in out
    assert doc["controller"] == "pid-paper" and doc["plant"] == "calibrated+twin"
    assert doc["fans"] is False and doc["physical_limit_fans_Hz"] is None
    assert doc["physical_limit_passive_Hz"] == 0.0661
    trials = doc["trials"]
    assert 1 <= len(trials) <= bandwidth_trials_bound(0.02, 0.2, 0.5)
    for t in trials:
        assert t["ok"] == (t["max_error_deg"] <= 3.0)
        assert t["max_true_temperature_C"] <= 150.0 + 1e-6
    passing = [t["frequency_Hz"] for t in trials if t["ok"]]
    assert doc["frequency_Hz"] == (max(passing) if passing else 0.0) > 0
    assert doc["fraction_of_physical_limit"] == pytest.approx(doc["frequency_Hz"] / 0.0661)
    js = tmp_path / "bw.json"
    before = js.read_text()
    r = runner.invoke(app, argv)
    one_line_error(r, "exists", "--overwrite")
    assert js.read_text() == before


@pytest.mark.slow
def test_pid_search_never_beats_the_physical_limit(tmp_path: Path) -> None:
    _, doc, _ = _search(tmp_path)
    assert 0.06 < doc["physical_limit_passive_Hz"] < 0.07  # calibrated: 0.0661 Hz
    assert 0 < doc["frequency_Hz"] <= doc["physical_limit_passive_Hz"]


def test_the_json_is_never_the_model_file(tmp_path: Path, one_line_error) -> None:
    f = tmp_path / "m.json"
    f.write_text(params.to_toml(params.load("calibrated")))
    r = runner.invoke(app, ["bandwidth", "--model", str(f), "--json", str(f), "--overwrite"])
    one_line_error(r, "input")
