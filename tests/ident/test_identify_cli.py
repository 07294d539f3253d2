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


# --------------------------------------------------------------------------- outputs
def _outputs(tmp_path: Path) -> list[Path]:
    return [tmp_path / n for n in ("f.toml", "f.json", "f.png")]


def test_report_onto_the_input_log_is_refused_and_the_log_untouched(log_file: Path,
                                                                    tmp_path: Path) -> None:
    before = log_file.read_bytes()
    r = runner.invoke(_app(), ["identify", str(log_file), "--out", str(tmp_path / "f.toml"),
                               "--report", str(log_file)])
    assert r.exit_code == 2
    assert "is the input log; an input is never overwritten" in r.output
    assert log_file.read_bytes() == before
    assert not any(p.exists() for p in _outputs(tmp_path))


@pytest.mark.parametrize("which", ["--report", "--plot"])
def test_an_unwritable_output_is_found_before_fitting(log_file: Path, tmp_path: Path,
                                                      which: str) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    bad = blocker / ("r.json" if which == "--report" else "p.png")
    r = runner.invoke(_app(), ["identify", str(log_file), "--out", str(tmp_path / "f.toml"),
                               which, str(bad)])
    assert r.exit_code == 2, r.output
    assert f"{which}: cannot write into" in r.output and "Traceback" not in r.output
    assert "Gauss-Newton" not in r.output  # no fit was run
    assert not (tmp_path / "f.toml").exists()


def test_existing_outputs_need_overwrite(log_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "f.toml"
    out.write_text("# an earlier fit\n")
    r = runner.invoke(_app(), ["identify", str(log_file), "--out", str(out), "--no-progress"])
    assert r.exit_code == 2
    assert "f.toml exists; pass --overwrite" in r.output
    assert out.read_text() == "# an earlier fit\n"
    r = runner.invoke(_app(), ["identify", str(log_file), "--out", str(out), "--overwrite",
                               "--fix", "C_th", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert params.load(out).name == "f"
    assert not list(tmp_path.glob(".*part*"))  # no temporary files left


def test_fit_k_c_warns_about_the_correlation(log_file: Path, tmp_path: Path) -> None:
    r = runner.invoke(_app(), ["identify", str(log_file), "--out", str(tmp_path / "f.toml"),
                               "--fit", "k,c", "--max-iter", "3", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "'c' and 'k' are fitted together but c and k enter only as c/k" in r.output
    assert "'k' and 'c' are strongly correlated (+1.000)" in r.output
    rep = json.loads((tmp_path / "f.json").read_text())
    assert abs(rep["correlation"][0][1]) > 0.999


def test_rig_log_reports_temperatures_unmeasured(tmp_path: Path, truth: params.WristParams
                                                 ) -> None:
    from tcawrist.hardware.runlog import RunLog

    res = simulate(WristModel(truth), _drive, 200.0, method="rk4")
    rng = np.random.default_rng(8)
    log = tmp_path / "rig.csv"
    with RunLog(log) as rl:
        for k in range(res.t.size):
            rl.write({"t_s": res.t[k],
                      "meas_theta_deg": math.degrees(res.theta[k]) + rng.normal(0, 0.03),
                      "meas_phi_deg": math.degrees(res.phi[k]),
                      "P1_W": res.u[k, 0], "P2_W": res.u[k, 1], "P3_W": res.u[k, 2],
                      "T1_est_C": 80.0, "T2_est_C": 80.0, "T3_est_C": 80.0})
    out = tmp_path / "f.toml"
    r = runner.invoke(_app(), ["identify", str(log), "--out", str(out), "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "pose: measured; temperatures: unmeasured" in r.output
    assert "T*_est_C columns are the guard's estimates and are never fitted" in r.output
    rep = json.loads(out.with_suffix(".json").read_text())
    assert rep["fitted"] == ["c", "C_th"] and rep["temperatures_used"] == [False] * 3
    assert rep["temperatures"] == "unmeasured" and rep["pose_source"] == "measured"
    c = {e["name"]: e for e in rep["estimates"]}["c"]
    assert c["value"][0] == pytest.approx(truth.tca.thermal_force_N_per_K, rel=0.01)
    assert c["model_error_low"][0] < c["ci_low"][0] < c["ci_high"][0] < c["model_error_high"][0]


@pytest.mark.parametrize(("edit", "message"), [
    ("spike", "above the 7.2 W a channel can deliver"),
    ("binary", "binary data"),
])
def test_bad_logs_are_one_line_errors(log_file: Path, tmp_path: Path, edit: str,
                                      message: str) -> None:
    f = tmp_path / "bad.csv"
    if edit == "spike":
        lines = log_file.read_text().splitlines()
        header = lines[0].split(",")
        row = lines[51].split(",")
        row[header.index("P2_W")] = "1e6"
        lines[51] = ",".join(row)
        f.write_text("\n".join(lines) + "\n")
    else:
        f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    r = runner.invoke(_app(), ["identify", str(f), "--out", str(tmp_path / "o.toml"),
                               "--no-progress"])
    assert r.exit_code == 2
    err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and message in err[0], r.output
    assert not (tmp_path / "o.toml").exists()
