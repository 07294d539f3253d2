"""``tcawrist arm``: track and show, their outputs, and one-line user errors (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from tcawrist.cli import arm as arm_cli


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    a = typer.Typer()

    @a.callback()
    def _root() -> None:
        """Test root."""

    arm_cli.register(a)
    return a


def _run(app: typer.Typer, *args: str) -> object:
    return CliRunner().invoke(app, ["arm", *args])


SHORT = ("--trajectory", "circle-fast", "-o", "period_s=8", "--lead-in", "1", "--no-progress")


def test_track_writes_log_metrics_and_figure_and_refuses_to_overwrite(
        app: typer.Typer, tmp_path: Path) -> None:
    r = _run(app, "track", *SHORT, "--controller", "pid-tuned", "--out", str(tmp_path))
    assert r.exit_code == 0, r.output
    stem = tmp_path / "arm_circle-fast_pid-tuned"
    log = stem.with_suffix(".csv")
    js = json.loads(Path(f"{stem}_metrics.json").read_text())
    assert log.is_file() and Path(f"{stem}_top_view.png").stat().st_size > 10_000
    assert js["modules"] == 3 and js["arm_metrics"]["tip_rmse_mm"] > 0
    assert len(js["arm_metrics"]["modules"]) == 3
    header = log.read_text().splitlines()[0].split(",")
    assert "ref_theta3_deg" in header and "meas_phi3_deg" in header and "P9_W" in header
    again = _run(app, "track", *SHORT, "--controller", "pid-tuned", "--out", str(tmp_path))
    assert again.exit_code == 2 and "exists" in again.output
    assert len(again.output.strip().splitlines()) == 1
    gif = tmp_path / "run.gif"
    r = _run(app, "show", "--log", str(log), "--gif", str(gif), "--max-frames", "3")
    assert r.exit_code == 0, r.output
    assert gif.stat().st_size > 1000


@pytest.mark.parametrize(("args", "message"), [
    (("track", "--controller", "lqr"), "--controller"),
    (("track", "--trajectory", "star"), "--trajectory"),
    (("track", "--modules", "2", "--arm", "arm3"), "has 3 modules"),
    (("track", "--modules", "0"), "--modules"),
    (("track", "--arm", "no_such_arm.toml"), "--arm"),
    (("track", "-o", "radius_deg=3"), "unknown option"),
    (("track", "--trajectory", "circle", "-o", "radius_mm=900"), "beyond"),
    (("track", "--lead-in", "-1"), "--lead-in"),
    (("track", "--plant", "rig"), "--plant"),
    (("show", "--pose", "10,0,10"), "--pose"),
    (("show", "--pose", "120,0"), "[0, 90]"),
    (("show", "--out", "arm.txt"), ".png"),
    (("show", "--gif", "a.gif"), "needs --log"),
    (("show", "--log", "missing.csv"), "does not exist"),
])
def test_user_errors_are_one_line_and_exit_2(app: typer.Typer, tmp_path: Path,
                                             args: tuple[str, ...], message: str) -> None:
    r = _run(app, *args, *(("--out", str(tmp_path)) if args[0] == "track" else ()))
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output


def test_show_draws_a_pose_and_reads_only_arm_logs(app: typer.Typer, tmp_path: Path) -> None:
    png = tmp_path / "arm.png"
    r = _run(app, "show", "--pose", "15,0,15,120,15,240", "--out", str(png))
    assert r.exit_code == 0, r.output
    assert png.stat().st_size > 10_000
    r = _run(app, "show", "--pose", "15,0", "--out", str(png))
    assert r.exit_code == 2 and "exists" in r.output
    wrist_log = tmp_path / "wrist.csv"
    wrist_log.write_text("t_s,theta_deg,phi_deg\n0,1,2\n")
    r = _run(app, "show", "--log", str(wrist_log))
    assert r.exit_code == 2 and "not a log of a 3-module arm" in r.output


def test_default_arm_of_a_module_count() -> None:
    a = arm_cli.arm_params_for(4, None)
    assert a.n_modules == 4 and a.counts == (3, 3, 2, 1)
    assert arm_cli.arm_params_for(3, None).name == "arm3"
