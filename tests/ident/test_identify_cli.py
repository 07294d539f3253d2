"""`tcawrist identify`: writes a TOML that `params.load` reads, a JSON report and a PNG."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from tcawrist import params
from tcawrist.cli.identify import register
from tcawrist.model import WristModel
from tcawrist.sim import SimResult, simulate

runner = CliRunner()
PAPER = params.load("paper")


def _app() -> typer.Typer:
    app = typer.Typer()
    register(app)

    @app.command("noop", hidden=True)
    def _noop() -> None:  # a second command keeps typer from collapsing to one command
        pass

    return app


def _drive(t: float) -> np.ndarray:
    ph = 2 * np.pi * np.arange(3) / 3
    return 1.5 * (1 - np.cos(2 * np.pi * t / 120 - ph)) + 0.5 * (1 - np.cos(2 * np.pi * t / 17
                                                                             - ph))


@pytest.fixture(scope="module")
def truth() -> params.WristParams:
    t = PAPER.tca
    return PAPER.replace(tca={"thermal_force_N_per_K": 1.12 * t.thermal_force_N_per_K,
                              "thermal_mass_J_per_K": 0.85 * t.thermal_mass_J_per_K})


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory, truth: params.WristParams) -> Path:
    res = simulate(WristModel(truth), _drive, 200.0, method="rk4")
    rng = np.random.default_rng(7)
    th, ph = res.theta, res.phi
    a = th * np.cos(ph) + rng.normal(0, math.radians(0.05), th.size)
    b = th * np.sin(ph) + rng.normal(0, math.radians(0.05), th.size)
    x = res.x.copy()
    x[:, 0], x[:, 1] = np.hypot(a, b), np.mod(np.arctan2(b, a), 2 * np.pi)
    x[:, 2:] = np.nan  # pose and powers only
    path = tmp_path_factory.mktemp("ident") / "exp4.csv"
    SimResult(res.t, x, res.u).save(path)
    return path


def test_identify_writes_loadable_toml_report_and_plot(log_file: Path, tmp_path: Path,
                                                       truth: params.WristParams) -> None:
    out = tmp_path / "fitted.toml"
    r = runner.invoke(_app(), ["identify", str(log_file), "--params", "paper", "--out",
                               str(out)])
    assert r.exit_code == 0, r.output
    fitted = params.load(out)
    assert fitted.name == "fitted"
    assert fitted.tca.thermal_force_N_per_K == pytest.approx(truth.tca.thermal_force_N_per_K,
                                                             rel=0.01)
    assert fitted.tca.thermal_mass_J_per_K == pytest.approx(truth.tca.thermal_mass_J_per_K,
                                                            rel=0.01)
    assert fitted.tca.stiffness_N_per_m == PAPER.tca.stiffness_N_per_m  # held
    rep = json.loads(out.with_suffix(".json").read_text())
    assert rep["fitted"] == ["c", "C_th"]
    assert "lam" in rep["held_at_start"] and "k" in rep["held_at_start"]
    est = {e["name"]: e for e in rep["estimates"]}
    c = est["c"]
    assert c["ci_low"][0] < truth.tca.thermal_force_N_per_K < c["ci_high"][0]
    assert len(rep["correlation"]) == 2
    v = rep["validation"]["rmse_pose_deg"]
    assert v["fitted"] < 0.08 < v["start"]
    assert rep["identifiability"]["identifiable_subset"] == ["c", "C_th"]
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert "held at start values" in r.output and "undetermined" in r.output


def test_identify_fix_removes_parameters(log_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "f.toml"
    r = runner.invoke(_app(), ["identify", str(log_file), "--out", str(out), "--fix", "C_th",
                               "--report", str(tmp_path / "r.json")])
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["fitted"] == ["c"]
    assert params.load(out).tca.thermal_mass_J_per_K == PAPER.tca.thermal_mass_J_per_K


@pytest.mark.parametrize(("args", "message"), [
    (["--fit", "stiffness"], "unknown parameter 'stiffness'"),
    (["--fit", "c,c1"], "overlap"),
    (["--out", "x.json"], "must end in .toml"),
    (["--holdout", "0.95"], "held-out fraction"),
    (["--params", "nope"], "no such parameter file or preset"),
])
def test_identify_option_errors(log_file: Path, tmp_path: Path, args: list[str],
                                message: str) -> None:
    argv = ["identify", str(log_file), "--out", str(tmp_path / "o.toml"), *args]
    r = runner.invoke(_app(), argv)
    assert r.exit_code == 2, r.output
    assert message in r.output


def test_identify_bad_log_is_named(tmp_path: Path) -> None:
    f = tmp_path / "bad.csv"
    f.write_text("t_s,theta_deg,phi_deg,P1_W,P2_W\n0,0,0,0,0\n0.1,0,0,0,0\n")
    r = runner.invoke(_app(), ["identify", str(f), "--out", str(tmp_path / "o.toml")])
    assert r.exit_code == 2
    assert "missing column(s) P3_W" in r.output
