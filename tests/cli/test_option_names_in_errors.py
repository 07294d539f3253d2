"""Errors name the option the user typed, in the user's units, not an internal field."""

from __future__ import annotations

import dataclasses

import pytest
from typer.testing import CliRunner

from tcawrist import params
from tcawrist.cli.main import app
from tcawrist.params import FanParams


@pytest.fixture
def fans_toml(tmp_path):
    p = dataclasses.replace(params.load("calibrated"), fan=FanParams())
    path = tmp_path / "fans.toml"
    path.write_text(params.to_toml(p))
    return path


@pytest.mark.parametrize(("argv", "expected"), [
    (["rig", "emulate", "--speed", "0"], "error: --speed must be in (0, 100], got 0.0"),
    (["rig", "run", "--port", "/dev/null", "--arm", "arm3", "--trajectory", "star"],
     "error: --trajectory: an arm follows one of square"),
    (["rig", "run", "--port", "/dev/null", "--arm", "arm3", "--trajectory", "circle", "-o",
      "radius_mm=-1"], "error: --option: circle: option radius_mm=-1 is out of range"),
    (["rig", "run", "--port", "/dev/null", "--model", "nope.toml"],
     "error: --model: nope.toml: no such parameter file"),
    (["arm", "track", "--trajectory", "circle", "-o", "radius_mm=-1"],
     "error: --option: circle: option radius_mm=-1 is out of range"),
])
def test_the_error_names_the_option(tmp_path, monkeypatch, argv, expected):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, argv)
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(expected), r.output
    assert list(tmp_path.iterdir()) == []


def test_an_emulated_fan_count_that_does_not_match_names_fan_channels(tmp_path, monkeypatch,
                                                                      fans_toml):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["rig", "emulate", "--fan-channels", "3", "--params",
                                 str(fans_toml)])
    assert r.exit_code == 2
    assert r.output.strip().startswith("error: --fan-channels: 1 fan(s), but the [fan] "
                                       "section"), r.output
