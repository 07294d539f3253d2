"""Fans on the rig, over the serial link against the emulator: the plant contract with fan
channels (``PlantSpec(n_channels=3 + n_fans, n_fans=...)``), the link's CONFIGURE and
SET_FANS, fan telemetry in the log columns, a stalled fan's applied duty, and ``rig run``
with a ``[fan]`` section."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tcawrist import params
from tcawrist.hardware import protocol as proto
from tcawrist.hardware.emulator import TWIN_THERM, EmulatorProcess, therm_args
from tcawrist.hardware.link import LinkConfig, RigLink, check_fan_channels
from tcawrist.hardware.orientation import Calibration
from tcawrist.hardware.rig import FanOptions, RigPlant, fan_telemetry_columns
from tcawrist.hardware.runlog import rig_columns

SPEED = 4.0
DT = 0.1


def _advance_until(plant: RigPlant, seconds: float, u: np.ndarray) -> list[dict]:
    rows = []
    for _ in range(int(round(seconds / DT))):
        plant.apply(u)
        plant.advance()
        rows.append(plant.telemetry())
    return rows


def test_fan_channels_in_the_loop_and_a_stalled_fan() -> None:
    """Fans 1-3 on channels 3-5, fan 2 stalls at 0.5 s: it reads 0 rpm at full duty, is
    flagged after 2 s of device time and its applied duty is 0 from then on."""
    with EmulatorProcess("--speed", str(SPEED), "--fan-channels", "3,4,5",
                         "--fan-stall-after", "0.5", "--fan-stall", "2",
                         *therm_args(TWIN_THERM)) as emu, \
            RigLink(emu.path, LinkConfig(fan_channels=(3, 4, 5))) as link:
        plant = RigPlant(link, Calibration(), DT, time_scale=SPEED, stale_s=0.5,
                         device_bound=TWIN_THERM)
        spec = plant.spec
        assert (spec.n_channels, spec.n_fans, spec.n_heaters) == (6, 3, 3)
        np.testing.assert_array_equal(spec.max_power_W[3:], [1.0, 1.0, 1.0])
        assert plant.telemetry_columns[-4:] == fan_telemetry_columns(3)
        assert fan_telemetry_columns(3) == ("fan1_rpm", "fan2_rpm", "fan3_rpm", "fans_stalled")
        plant.reset()
        u = np.array([1.0, 0.0, 0.0, 1.0, 1.0, 0.25])
        rows = _advance_until(plant, 4.0, u)
        applied = plant.apply(u)
        events = list(plant.events)
        ft, _ = link.latest_fans()
    assert ft is not None and ft.fan_mask == 0x38 and ft.duties == (65535, 65535, 16384)
    last = rows[-1]
    assert "fan1_duty" not in last  # the loop logs the applied duties (apply's return)
    assert last["fan1_rpm"] == pytest.approx(3000, abs=5)
    assert last["fan2_rpm"] == 0.0  # stalled
    assert last["fan3_rpm"] == pytest.approx(750, abs=5)  # 0.25 x 3000 rpm, not stalled
    assert last["fans_stalled"] == 2.0  # bit of fan 2
    assert applied[:3] == pytest.approx([1.0, 0.0, 0.0], abs=2e-4)
    np.testing.assert_allclose(applied[3:], [1.0, 0.0, 16384 / 65535])
    assert plant.fan_stall_events == 1
    assert any("fan 2 (channel 4) stalled" in e for e in events)
    # the stall is declared no earlier than stall_after_s after the first slow reading
    first = next(i for i, r in enumerate(rows) if r["fans_stalled"])
    assert first * DT >= FanOptions().stall_after_s


@pytest.mark.slow
def test_held_fans_keep_the_wrist_contract_and_log_their_duty(tmp_path: Path) -> None:
    with EmulatorProcess("--speed", str(SPEED), "--fan-channels", "9",
                         *therm_args(TWIN_THERM)) as emu, \
            RigLink(emu.path, LinkConfig(fan_channels=(9,))) as link:
        plant = RigPlant(link, Calibration(), DT, time_scale=SPEED, stale_s=0.5,
                         device_bound=TWIN_THERM, fans=FanOptions(hold=(0.5,)))
        assert (plant.spec.n_channels, plant.spec.n_fans) == (3, 0)
        plant.reset()
        rows = _advance_until(plant, 2.0, np.array([0.5, 0.5, 0.5]))
        assert plant.apply(np.zeros(3)).shape == (3,)
        with pytest.raises(ValueError, match="expected 3 inputs"):
            plant.apply(np.zeros(4))
        plant.stop()  # zero power and the fans at full speed
        time.sleep(0.1)
        ft, _ = link.latest_fans()
    assert rows[-1]["fan1_duty"] == pytest.approx(0.5, abs=1e-4)
    # 0.5 x 3000 rpm, within the spin-up/down the last 500 ms window may still hold
    assert rows[-1]["fan1_rpm"] == pytest.approx(1500, abs=30)
    assert ft is not None and ft.duties == (65535,)
    cols = rig_columns(1, 3, plant.telemetry_columns)
    assert cols[-3:] == ("fan1_duty", "fan1_rpm", "fans_stalled")
    assert plant.telemetry_columns[-3:] == fan_telemetry_columns(1, held=True)


def test_fan_channel_rules() -> None:
    with pytest.raises(ValueError, match="cannot drive a fan; the firmware allows channels 3"):
        LinkConfig(fan_channels=(6,))
    with pytest.raises(ValueError, match="shares its timer with TCA channel 4"):
        LinkConfig(channels=(0, 1, 4), fan_channels=(3,))
    with pytest.raises(ValueError, match="distinct"):
        check_fan_channels((3, 3), (0, 1, 2))
    assert LinkConfig(fan_channels=(5, 3, 4)).fan_mask == 0x38
    with pytest.raises(ValueError, match=r"FanOptions.hold: duties in \[0, 1\]"):
        FanOptions(hold=(2.0,))
    link = RigLink("/dev/null", LinkConfig(fan_channels=(5, 3, 4)))
    # fan order (5, 3, 4) -> SET_FANS in ascending channel order; NaN runs a fan full
    duties, cmd = link.fans_to_duties([0.2, float("nan"), -1.0])
    assert duties == (65535, 0, round(0.2 * 65535))
    np.testing.assert_allclose(cmd, [round(0.2 * 65535) / 65535, 1.0, 0.0])


def _fan_model_file(tmp_path: Path, placement: str = "per_tca") -> Path:
    p = params.load("paper")
    p = dataclasses.replace(p, name="paper_fans",
                            fan=params.FanParams(placement=params.FanPlacement(placement)))
    path = tmp_path / "paper_fans.toml"
    path.write_text(params.to_toml(p))
    return path


@pytest.mark.slow
def test_cli_rig_run_with_fans_against_the_emulator(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import tcawrist.cli.rig as rig_cli

    monkeypatch.setattr(rig_cli, "_memory_path", lambda port: tmp_path / "thermal.json")
    model = _fan_model_file(tmp_path)
    app = rig_cli.make_app()
    runner = CliRunner()
    with EmulatorProcess("--speed", "5", "--fan-channels", "3,4,5",
                         *therm_args(TWIN_THERM)) as emu:
        r = runner.invoke(app, ["run", "--port", emu.path, "--duration", "3", "--speed", "5",
                                "--model", str(model), "--fan-duty", "1,0.5,0",
                                "--therm", "c_min_J_per_K=0.76", "--therm",
                                "lambda_min_W_per_K=0.0214", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    log = tmp_path / "run" / "rig_circle_pid.csv"
    header = log.read_text().splitlines()[0].split(",")
    assert header[-7:] == list(fan_telemetry_columns(3, held=True))
    last = dict(zip(header, log.read_text().splitlines()[-2].split(","), strict=True))
    assert float(last["fan1_duty"]) == 1.0 and float(last["fan3_duty"]) == 0.0
    # 0.5 x 3000 rpm (the fans start the run at full speed: the tail of the spin-down)
    assert float(last["fan2_rpm"]) == pytest.approx(1500, abs=30)
    meta = json.loads((tmp_path / "run" / "rig_circle_pid.meta.json").read_text())
    assert meta["fan_channels"] == [3, 4, 5] and meta["fan_duty"] == [1.0, 0.5, 0.0]
    summary = json.loads((tmp_path / "run" / "rig_circle_pid_metrics.json").read_text())
    assert summary["fans"]["stall_events"] == 0 and summary["fans"]["in_loop"] is False


@pytest.mark.slow
def test_cli_rig_run_with_a_fan_controller_against_the_emulator(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The fans as loop inputs: the paper's PID with its fan policy (pid-paper-fans) behind
    the loop's FanGuard, through RigPlant's fan channels and the emulated fans."""
    import tcawrist.cli.rig as rig_cli

    monkeypatch.setattr(rig_cli, "_memory_path", lambda port: tmp_path / "thermal.json")
    model = _fan_model_file(tmp_path)
    with EmulatorProcess("--speed", "5", "--fan-channels", "3,4,5",
                         *therm_args(TWIN_THERM)) as emu:
        r = CliRunner().invoke(rig_cli.make_app(), [
            "run", "--port", emu.path, "--duration", "6", "--speed", "5", "--model",
            str(model), "--controller", "pid-paper-fans", "--therm", "c_min_J_per_K=0.76",
            "--therm", "lambda_min_W_per_K=0.0214", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    log = tmp_path / "run" / "rig_circle_pid-paper-fans.csv"
    lines = log.read_text().splitlines()
    header = lines[0].split(",")
    for c in ("fan1_duty", "fan3_req_duty", "fan2_rpm", "fans_stalled", "P3_W"):
        assert c in header
    assert "P4_W" not in header
    rows = [dict(zip(header, x.split(","), strict=True)) for x in lines[1:-1]]
    duties = np.array([[float(r[f"fan{k}_duty"]) for k in (1, 2, 3)] for r in rows])
    assert set(np.unique(duties)) <= {0.0, 1.0} and duties.max() == 1.0  # on/off policy
    on = [r for r in rows if float(r["fan1_duty"]) == 1.0]
    assert on and max(float(r["fan1_rpm"]) for r in on) > 2000  # the emulated fan turns
    summary = json.loads((tmp_path / "run" / "rig_circle_pid-paper-fans_metrics.json")
                         .read_text())
    assert summary["fans"]["in_loop"] is True and summary["stop_reason"] == "completed"


@pytest.mark.parametrize(("args", "message"), [
    (["--fan-duty", "1"], "has no [fan] section"),
    (["--model", "{fans}", "--fan-duty", "2"], "--fan-duty: need 1 or 3 duties in [0, 1]"),
    (["--model", "{fans}", "--fan-duty", "1", "--controller", "nmpc-fans"],
     "--fan-duty: holds the fans at a fixed duty, but 'nmpc-fans' drives them"),
    (["--controller", "pid-paper-fans"], "--controller: controller 'pid-paper-fans' drives fans"),
    (["--model", "{fans}", "--fan-duty", "1", "--fan-channels", "3,4"],
     "--fan-channels: the [fan] section has 3 fan(s)"),
    (["--model", "{fans}", "--fan-duty", "1", "--channels", "0,1,5"],
     "fan channel 3 shares its timer with TCA channel 5"),
    (["--model", "{fans}", "--fan-duty", "1", "--fan-channels", "0,6,7"],
     "0 cannot drive a fan"),
])
def test_cli_fan_options_are_one_line_errors(tmp_path: Path, args: list[str],
                                             message: str) -> None:
    from tcawrist.cli.rig import make_app

    fans = str(_fan_model_file(tmp_path))
    argv = ["run", "--port", "/dev/ttyNOPE", "--out", str(tmp_path / "o"),
            *[a.replace("{fans}", fans) for a in args]]
    r = CliRunner().invoke(make_app(), argv)
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()


def test_emulate_fan_options_are_checked() -> None:
    from tcawrist.cli.rig import make_app

    runner = CliRunner()
    for argv, msg in ((["--fan-channels", "3,4"], "one (shared) or three"),
                      (["--fan-stall-after", "1"], "needs --fan-channels"),
                      (["--fan-channels", "9", "--fan-stall", "2"], "--fan-stall: a fan"),
                      (["--fan-max-rpm", "0"], "--fan-max-rpm")):
        r = runner.invoke(make_app(), ["emulate", "--die-after", "0.01", *argv])
        assert r.exit_code == 2 and msg in r.output, (argv, r.output)


def test_firmware_without_fan_support_is_named() -> None:
    """A firmware that does not know CONFIGURE answers UNKNOWN_TYPE: the handshake names it."""
    link = RigLink("/dev/null", LinkConfig(fan_channels=(3, 4, 5)))
    link._request_reply = lambda msg: proto.Nak(  # type: ignore[method-assign]  # noqa: SLF001
        nak_seq=0, nak_type=int(msg.TYPE), code=int(proto.NakCode.UNKNOWN_TYPE))
    rep = proto.HelloReply(firmware_version=(0, 2, 0), n_channels=12)
    from tcawrist.hardware.link import FirmwareMismatchError

    with pytest.raises(FirmwareMismatchError, match=r"firmware 0\.2\.0: it has no fan support"):
        link._configure(rep)  # noqa: SLF001


def test_skipped_periods_advance_the_hosts_copy_of_the_device_bound() -> None:
    """A host that wakes up late: the last command held for every skipped period, so the
    host's copy of the firmware's thermal bound advances once per skipped period (else it
    runs colder than the device's and the host would ask for what the device cuts)."""
    from types import SimpleNamespace

    from tcawrist.hardware.rig import RigPlant

    plant = object.__new__(RigPlant)  # wait_next alone, without a link
    calls: list[np.ndarray] = []
    plant.period_wall = plant.dt = 0.01
    plant._t0 = time.monotonic() - 10.5 * plant.period_wall  # ten periods behind
    plant.k, plant.deadline_misses, plant.spin_s = 0, 0, 1e-3
    plant.bound = SimpleNamespace(advance=lambda u: calls.append(np.array(u)))
    plant.commanded_W = np.array([1.0, 2.0, 3.0])
    plant.periods, plant.lates, plant._prev_wake = [], [], time.monotonic()
    plant.link = SimpleNamespace(lost=None)
    plant._update_fans = lambda: None
    plant._pose_now = lambda: np.zeros(2)
    plant.wait_next()
    assert plant.deadline_misses >= 9
    assert len(calls) == plant.deadline_misses
    assert all(np.array_equal(c, [1.0, 2.0, 3.0]) for c in calls)
