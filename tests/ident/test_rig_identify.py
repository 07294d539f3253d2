"""`tcawrist rig identify`: the designed excitation, and the whole workflow on the emulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from tcawrist import params
from tcawrist.cli.rig_identify import OUTPUT_NAMES, add_commands
from tcawrist.hardware.emulator import THERM
from tcawrist.ident.excitation import design_excitation, device_bound_peak_K, device_cut_K
from tcawrist.model.thermal import ThermalStep

PAPER = params.load("paper")
runner = CliRunner()


def _app() -> typer.Typer:
    app = typer.Typer()
    add_commands(app)

    @app.command("noop", hidden=True)
    def _noop() -> None:  # a second command keeps typer from collapsing to one command
        pass

    return app


def _peak(p: params.WristParams, design, lam_scale: float = 1.0) -> np.ndarray:  # noqa: ANN001
    """Highest temperature of the thermal model (Eq. 1, exact step) under the design."""
    th = ThermalStep.of(p, 0.1, conductance_scale=lam_scale)
    T = np.full(3, p.environment.ambient_C)
    peak = T.copy()
    for t in 0.1 * np.arange(int(design.duration_s / 0.1)):
        T = th.step(T, design.powers(t))
        peak = np.maximum(peak, T)
    return peak


def test_design_follows_tau_and_keeps_the_estimate_below_t_max_minus_margin() -> None:
    d = design_excitation(PAPER, margin_K=20.0, model_error=0.3)
    tau = PAPER.thermal_time_constant_s
    assert d.periods_s == pytest.approx((2.5 * tau, 3.4 * tau, 4.6 * tau))
    assert d.duration_s == pytest.approx(max(600.0, 16 * tau))
    limit = PAPER.supply.max_temperature_C - 20.0
    nominal = _peak(PAPER, d)
    assert np.all(nominal < limit)
    np.testing.assert_allclose(nominal, d.peak_temperature_C, atol=1.5)  # the bound is tight
    # safe for a TCA that cools 30 % worse: it peaks a little below T_max - margin (its
    # longer time constant filters the sines more than the design assumes)
    weak = _peak(PAPER, d, lam_scale=0.7)
    assert np.all(weak <= limit + 0.5) and np.all(weak > limit - 12)
    assert d.powers(0.0) == pytest.approx(np.zeros(3))  # starts from rest
    assert max(d.amplitudes_W) == pytest.approx(min(d.amplitudes_W), rel=0.2)


def test_design_respects_the_firmware_thermal_bound() -> None:
    d = design_excitation(PAPER, device=THERM, full_power_W=PAPER.max_power_W)
    free = design_excitation(PAPER)
    assert all(a < b for a, b in zip(d.amplitudes_W, free.amplitudes_W, strict=True))
    t = 0.1 * np.arange(int(d.duration_s / 0.1))
    P = np.array([d.powers(v) for v in t])
    peak = device_bound_peak_K(P, PAPER.max_power_W, THERM, 0.1)
    cut = device_cut_K(THERM)
    assert np.all(peak <= cut - 5.0 + 0.01) and np.all(peak > cut - 6.0)


def test_cli_refuses_existing_outputs_before_connecting(tmp_path: Path) -> None:
    out = tmp_path / "ident"
    out.mkdir()
    (out / "fitted.toml").write_text("# earlier\n")
    r = runner.invoke(_app(), ["identify", "--port", "/dev/ttyNOPE7", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "fitted.toml exists; pass --overwrite" in r.output
    assert "no such device" not in r.output  # refused before opening the port
    r = runner.invoke(_app(), ["identify", "--port", "x", "--margin-K", "120", "--out",
                               str(tmp_path / "o2")])
    assert r.exit_code == 2 and "leaves less than 5 K above ambient" in r.output


@pytest.mark.slow
def test_cli_missing_port_after_the_design_is_one_line(tmp_path: Path) -> None:
    """With --overwrite the command designs the excitation (~8 s of simulation) and then
    finds no port: a one-line error, no traceback."""
    out = tmp_path / "ident"
    out.mkdir()
    (out / "fitted.toml").write_text("# earlier\n")
    r = runner.invoke(_app(), ["identify", "--port", "/dev/ttyNOPE7", "--out", str(out),
                               "--overwrite", "--thermal-memory", str(tmp_path / "m.json")])
    assert r.exit_code == 1 and "no such device" in r.output and "Traceback" not in r.output


@pytest.mark.slow
def test_rig_identify_against_the_emulator(tmp_path: Path) -> None:
    """Calibrate, then identify the emulated twin; the fitted file drives the next commands.

    300 s of rig time at speed 4 (about 90 s of wall time with the fit). The twin's
    per-TCA values and its convection growth (+0.2 %/K) differ from the paper start: the
    per-TCA fit brings the held-out pose error down to near the IMU noise.
    """
    from tcawrist.cli.rig import make_app
    from tcawrist.hardware.emulator import EmulatorProcess

    app = make_app()
    add_commands(app)
    out = tmp_path / "ident"
    cal = tmp_path / "calib.toml"
    with EmulatorProcess("--speed", "4", "--imu-noise-deg", "0.05", "--settle", "3") as emu:
        r = runner.invoke(app, ["calibrate", "--port", emu.path, "--out", str(cal),
                                "--seconds", "1", "--speed", "4"])
        assert r.exit_code == 0, r.output
        r = runner.invoke(app, ["identify", "--port", emu.path, "--duration", "300",
                                "--speed", "4", "--stale-ms", "3000", "--calibration", str(cal),
                                "--out", str(out), "--thermal-memory", str(tmp_path / "m.json"),
                                "--no-progress"])
    assert r.exit_code == 0, r.output
    assert all((out / n).exists() for n in OUTPUT_NAMES)
    fitted = params.load(out / "fitted.toml")  # what track --model / rig run --model read
    rep = json.loads((out / "fitted.json").read_text())
    assert rep["fitted"] == ["c1", "c2", "c3", "C_th1", "C_th2", "C_th3"]
    assert rep["temperatures"] == "unmeasured" and rep["pose_source"] == "measured"
    assert rep["guard_estimate_max_C"] < PAPER.supply.max_temperature_C - 20.0
    v = rep["validation"]["rmse_pose_deg"]
    assert v["fitted"] < 0.2 and v["fitted"] < 0.8 * v["start"]
    twin = params.load("twin")
    # the twin's TCA 2 has the largest gain (c x1.03 / lambda x0.96) and TCA 1 the smallest
    c_fit = np.asarray(fitted.twin.thermal_force_scale)
    assert int(np.argmax(c_fit)) == 1 and int(np.argmin(c_fit)) == 0
    gain_twin = np.asarray(twin.twin.thermal_force_scale) / np.asarray(
        twin.twin.conductance_scale)
    # convection growth makes the twin's effective conductance ~8 % higher when warm
    np.testing.assert_allclose(c_fit, gain_twin, rtol=0.15)
    assert math.isfinite(rep["estimates"][0]["model_error_low"][0])
    # identify --params accepts it as a start
    start = params.load(str(out / "fitted.toml"))
    assert start.tca.thermal_force_N_per_K == pytest.approx(PAPER.tca.thermal_force_N_per_K)


def test_rig_identify_never_replaces_its_log(tmp_path: Path) -> None:
    out = tmp_path / "ident"
    out.mkdir()
    log = out / "identify.csv"
    log.write_text("t_s\n0\n")
    r = runner.invoke(_app(), ["identify", "--port", "/dev/ttyNOPE7", "--out", str(out),
                               "--overwrite"])
    assert r.exit_code == 2 and "never overwritten" in r.output, r.output
    assert log.read_text() == "t_s\n0\n"
