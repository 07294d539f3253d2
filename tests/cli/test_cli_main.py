"""The main CLI: params show, simulate (writes a log and a figure), clear option errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from tcawrist.cli.main import app
from tcawrist.sim import read_log

runner = CliRunner()


def test_params_show_prints_units() -> None:
    r = runner.invoke(app, ["params", "show", "paper"])
    assert r.exit_code == 0, r.output
    assert "stiffness_N_per_m" in r.output and "238" in r.output
    assert "P_max = 7.20 W" in r.output


def test_params_show_bad_file_names_key(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[tca]\nstiffness_N_per_m = -3\n")
    r = runner.invoke(app, ["params", "show", str(f)])
    assert r.exit_code == 2
    assert "tca.stiffness_N_per_m" in r.output


def test_simulate_writes_log_and_plot(tmp_path: Path) -> None:
    r = runner.invoke(
        app,
        [
            "simulate",
            "--input",
            "sine",
            "--tca",
            "1",
            "--freq",
            "0.0167",
            "--amplitude",
            "3W",
            "--duration",
            "30s",
            "--method",
            "rk4",
            "--out",
            str(tmp_path),
        ],
    )
    assert r.exit_code == 0, r.output
    log = read_log(tmp_path / "simulate.csv")
    assert log.t[-1] == 30.0 and len(log.t) == 301
    assert np.max(log.u[:, 0]) <= 3.0 + 1e-12 and np.all(log.u[:, 1:] == 0)
    assert abs(math.degrees(log.phi[-1]) - 90) < 0.1  # bends toward TCA 1
    png = (tmp_path / "simulate.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_parquet(tmp_path: Path) -> None:
    r = runner.invoke(
        app,
        [
            "simulate",
            "--input",
            "step",
            "--tca",
            "2",
            "--amplitude",
            "1W",
            "--duration",
            "5s",
            "--method",
            "rk4",
            "--format",
            "parquet",
            "--out",
            str(tmp_path),
        ],
    )
    assert r.exit_code == 0, r.output
    log = read_log(tmp_path / "simulate.parquet")
    assert np.all(log.u[:, 1] == 1.0)


def test_simulate_rejects_bad_options(tmp_path: Path) -> None:
    cases = [
        (["--amplitude", "9W"], "--amplitude: 9 W is outside [0, P_max = 7.2 W]"),
        (["--amplitude", "3 parsecs"], "--amplitude: cannot read"),
        (["--tca", "4"], "--tca"),
        (["--duration", "-1s"], "--duration"),
        (["--input", "square"], "--input"),
        (["--params", "nope"], "no such parameter file or preset"),
    ]
    for extra, msg in cases:
        r = runner.invoke(app, ["simulate", "--out", str(tmp_path), *extra])
        assert r.exit_code == 2, (extra, r.output)
        assert msg in r.output, (extra, r.output)
