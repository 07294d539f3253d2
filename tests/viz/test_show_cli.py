"""The ``show`` command, on a typer app built here (as the main app registers it)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import typer
from PIL import Image
from typer.testing import CliRunner

from tcawrist.cli.show import register
from tcawrist.sim import SimResult

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def root() -> None:
        """Test app (the callback keeps `show` a named subcommand)."""

    register(app)
    return app


def run(app: typer.Typer, *args: str):
    return CliRunner().invoke(app, ["show", *args])


def test_help_labels_degrees(app):
    res = run(app, "--help")
    assert res.exit_code == 0
    assert "--theta" in res.output and "degrees" in res.output


def test_draws_a_pose(app, tmp_path):
    out = tmp_path / "wrist.png"
    res = run(app, "--theta", "30", "--phi", "90", "--params", "paper", "--out", str(out))
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == PNG_MAGIC
    with Image.open(out) as im:
        assert im.size == (720, 720)  # 6 in at 120 dpi
    assert "wrote" in res.output and "theta = 30 deg" in res.output


@pytest.mark.parametrize(("args", "names"), [
    (["--theta", "120"], ["--theta", "120"]),
    (["--theta", "-1"], ["--theta"]),
    (["--theta", "nan"], ["--theta"]),
    (["--out", "wrist.jpg"], ["--out", ".png"]),
    (["--params", "no_such_preset"], ["--params", "no_such_preset"]),
    (["--gif", "x.gif"], ["--gif", "--log"]),
    (["--log", "missing.csv"], ["--log", "missing.csv"]),
    (["--log", "run.txt"], ["--log", ".csv"]),
])
def test_rejects_bad_options_with_a_message_naming_them(app, tmp_path, monkeypatch, args, names):
    monkeypatch.chdir(tmp_path)
    res = run(app, *args)
    assert res.exit_code == 2
    for name in names:
        assert name in res.output
    assert not list(tmp_path.glob("*.png")) and not list(tmp_path.glob("*.gif"))


def _log(tmp_path, n: int = 12):
    t = np.arange(n) * 0.5
    x = np.zeros((n, 7))
    x[:, 0] = np.radians(np.linspace(0.0, 15.0, n))
    x[:, 1] = np.radians(90.0)
    x[:, 4:7] = 25.0
    u = np.zeros((n, 3))
    u[:, 0] = 3.0
    return SimResult(t, x, u).save(tmp_path / "run.csv")


def test_animates_a_log(app, tmp_path):
    log = _log(tmp_path)
    gif = tmp_path / "anim.gif"
    res = run(app, "--log", str(log), "--gif", str(gif), "--max-frames", "4", "--fps", "4")
    assert res.exit_code == 0, res.output
    with Image.open(gif) as im:
        assert im.n_frames == 4
        assert im.info["duration"] == pytest.approx(250, abs=10)
    assert "4 frames of 12 samples" in res.output


def test_log_rejects_pose_options_and_wrong_gif_suffix(app, tmp_path):
    log = _log(tmp_path, n=3)
    res = run(app, "--log", str(log), "--theta", "10")
    assert res.exit_code == 2 and "--theta" in res.output
    res = run(app, "--log", str(log), "--gif", str(tmp_path / "a.mp4"))
    assert res.exit_code == 2 and "--gif" in res.output and ".gif" in res.output
    assert not (tmp_path / "a.mp4").exists()


def test_malformed_log_is_reported(app, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,theta_deg,phi_deg,P1_W,P2_W,P3_W\n0,0,0,1,0,0\n0.1,x,0,1,0,0\n")
    res = run(app, "--log", str(bad))
    assert res.exit_code == 2
    assert "--log" in res.output and "theta_deg" in res.output


def test_theta_limit_is_inclusive(app, tmp_path):
    out = tmp_path / "w90.png"
    res = run(app, "--theta", "90", "--phi", str(math.degrees(7 * math.pi / 6)),
              "--out", str(out))
    assert res.exit_code == 0, res.output
    assert out.stat().st_size > 0


# --------------------------------------------------------------------- --replay (live view)
def _closed_loop_log(tmp_path, n: int = 40):
    from tcawrist.sim.result import log_columns, write_columns

    t = 0.1 * np.arange(n)
    cols = {c: np.zeros(n) for c in log_columns()}
    cols["t_s"] = t
    cols["theta_deg"] = cols["meas_theta_deg"] = np.full(n, 4.0)
    cols["ref_theta_deg"] = np.full(n, 5.0)
    cols["phi_deg"] = cols["meas_phi_deg"] = cols["ref_phi_deg"] = 9.0 * t
    for i in range(3):
        cols[f"T{i + 1}_C"] = cols[f"T{i + 1}_est_C"] = np.full(n, 30.0)
    return write_columns(cols, tmp_path / "loop.parquet")


@pytest.fixture
def headless(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


def test_replay_writes_the_live_view_frame_and_gif(app, tmp_path, headless):
    log = _closed_loop_log(tmp_path)
    png, gif = tmp_path / "frame.png", tmp_path / "replay.gif"
    res = run(app, "--log", str(log), "--replay", "--out", str(png), "--gif", str(gif),
              "--max-frames", "3")
    assert res.exit_code == 0, res.output
    with Image.open(png) as im:
        assert im.size == (1100, 760)
    with Image.open(gif) as im:
        assert im.n_frames == 3
    assert "3 live-view frames of 40 rows" in res.output


@pytest.mark.parametrize(("args", "names"), [
    (["--replay"], ["--replay", "--log"]),
    (["--replay", "--log", "LOG"], ["--gif", "--out", "display"]),
    (["--replay", "--log", "LOG", "--out", "x.jpg"], ["--out", ".png"]),
    (["--replay", "--log", "LOG", "--gif", "x.mp4"], ["--gif", ".gif"]),
    (["--replay", "--log", "LOG", "--theta", "3"], ["--theta", "--replay"]),
    (["--replay", "--log", "LOG", "--gif", "a.gif", "--speed", "0"], ["--speed"]),
])
def test_replay_rejects_bad_options(app, tmp_path, monkeypatch, headless, args, names):
    log = _closed_loop_log(tmp_path)
    monkeypatch.chdir(tmp_path)
    res = run(app, *[str(log) if a == "LOG" else a for a in args])
    assert res.exit_code == 2, res.output
    for name in names:
        assert name in res.output
    assert not list(tmp_path.glob("*.gif")) and not list(tmp_path.glob("*.png"))


def test_show_never_replaces_an_image_without_overwrite(tmp_path) -> None:  # noqa: ANN001
    from typer.testing import CliRunner

    from tcawrist.cli.main import app

    target = tmp_path / "pose.png"
    target.write_bytes(b"keep me")
    r = CliRunner().invoke(app, ["show", "--theta", "10", "--out", str(target)])
    assert r.exit_code == 2 and "--overwrite" in r.output
    assert target.read_bytes() == b"keep me"
    r = CliRunner().invoke(app, ["show", "--theta", "10", "--out", str(target), "--overwrite"])
    assert r.exit_code == 0, r.output
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
