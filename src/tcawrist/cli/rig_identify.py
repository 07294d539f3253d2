"""`tcawrist rig identify`: excite the rig, log it, fit a model file (docs/identification.md).

The first step of a rig's first run: a designed open-loop excitation
(:func:`tcawrist.ident.excitation.design_excitation`: each TCA a raised sine at its own
period around the thermal time constant, amplitudes that keep the guard's estimate below
``T_max - margin``) is run on the rig (or the emulator) through the one closed loop
(:func:`tcawrist.control.loop.run_closed_loop` with an
:class:`~tcawrist.control.openloop.OpenLoopController`, the
:class:`~tcawrist.hardware.rig.RigPlant`, the thermal guard and a crash-safe
:class:`~tcawrist.hardware.runlog.RunLog`), then fitted (pose only: a rig measures no
temperature) and written as a parameter file that ``track --model``, ``rig run --model``
and ``identify --params`` accept, with the JSON report and the validation figure.

The rig CLI adds the command with :func:`add_commands`; heavy imports live inside it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["add_commands", "OUTPUT_NAMES", "RIG_FIT"]

EXIT_FAULT = 1
EXIT_USAGE = 2
#: Fitted by default: per TCA, c and C_th (with k and lambda held: the gain c/(k lambda) and
#: the time constant C_th/lambda of each TCA, what the pose determines).
RIG_FIT = "c1,c2,c3,C_th1,C_th2,C_th3"
#: Files written into ``--out``: log, fitted model, report, validation figure.
OUTPUT_NAMES = ("identify.csv", "fitted.toml", "fitted.json", "fitted.png")


def _fail(msg: str, code: int = EXIT_USAGE) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


class _Hold:
    """A reference that holds the straight pose (an open-loop run ignores it)."""

    def __init__(self, duration: float) -> None:
        self.duration = duration

    def at(self, t: Any) -> tuple[Any, Any]:
        import numpy as np

        z = np.zeros_like(np.asarray(t, float))
        return z, z


class _Progress:
    """Loop observer: forwards run time to a ``(done, total)`` callback, about 1 Hz."""

    def __init__(self, cb: Any, duration: float) -> None:
        self.cb, self.duration, self.last = cb, duration, -math.inf

    def on_period(self, row: dict[str, Any]) -> None:
        t = float(row["t_s"])
        if self.cb is not None and t - self.last >= 1.0:
            self.last = t
            self.cb(t, self.duration)


def add_commands(rig_app: typer.Typer) -> None:
    """Add ``identify`` to the ``rig`` sub-application."""

    @rig_app.command("identify")
    def identify(
        port: Annotated[str, typer.Option("--port", help="The Mega's serial port.")],
        params: Annotated[str, typer.Option(
            "--params", help="Start model (preset or TOML): designs the excitation, runs the "
            "guard and starts the fit.")] = "paper",
        out: Annotated[Path, typer.Option(
            "--out", help="Output folder: identify.csv (log), fitted.toml, fitted.json, "
            "fitted.png.")] = Path("runs/rig-identify"),
        duration: Annotated[float | None, typer.Option(
            "--duration", help="Experiment length in s (default max(600 s, 16 thermal time "
            "constants)).")] = None,
        rate: Annotated[float, typer.Option("--rate", help="Sample rate (Hz).")] = 10.0,
        margin: Annotated[float, typer.Option(
            "--margin-K", help="Keep the guard's temperature estimate this far below T_max "
            "(K).")] = 20.0,
        model_error: Annotated[float, typer.Option(
            "--model-error", help="Amplitudes stay safe for TCAs whose conductance is this "
            "fraction lower than the model's.")] = 0.3,
        max_power: Annotated[float | None, typer.Option(
            "--max-power", help="Peak power per TCA (W; default the duty-capped channel "
            "limit).")] = None,
        fit: Annotated[str, typer.Option(
            "--fit", help="Parameters to fit: per TCA the gain and time constant the pose "
            "determines (TCAs differ by tens of per cent between fabrications).")
        ] = RIG_FIT,
        fix: Annotated[str, typer.Option("--fix", help="Parameters held at the start.")] = "",
        holdout: Annotated[float, typer.Option("--holdout", help="Fraction held out for "
                                               "validation.")] = 0.3,
        calibration: Annotated[Path | None, typer.Option(
            "--calibration", help="IMU calibration file from 'rig calibrate'.")] = None,
        imu_port: Annotated[str | None, typer.Option(
            "--imu-port", help="N100 on its own serial adapter.")] = None,
        imu_baud: Annotated[int, typer.Option("--imu-baud", help="N100 baud rate.")] = 115200,
        channels: Annotated[str, typer.Option("--channels", help="Channels of TCA 1,2,3.")
                            ] = "0,1,2",
        duty_cap: Annotated[float, typer.Option("--duty-cap", help="Host duty limit.")] = 0.8,
        stale_ms: Annotated[float, typer.Option(
            "--stale-ms", help="Largest accepted IMU age (ms).")] = 100.0,
        reconnect: Annotated[float, typer.Option(
            "--reconnect-s", help="After a lost port, try to reopen it for this long (s).")
        ] = 3.0,
        speed: Annotated[float, typer.Option(
            "--speed", help="Only against 'rig emulate --speed': its time scale.")] = 1.0,
        boot_wait: Annotated[float, typer.Option(
            "--boot-wait", help="Wait for the boot HELLO_REPLY (s).")] = 3.0,
        thermal_memory: Annotated[Path | None, typer.Option(
            "--thermal-memory", help="The guard's memory of the TCA temperatures (default: "
            "the one 'rig run' uses for this port).")] = None,
        max_gap: Annotated[float, typer.Option(
            "--max-gap-s", help="Longest gap in the log (deadline misses) the fit bridges "
            "(s); the device's 0.5 s command watchdog is modelled in it.")] = 3.0,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace the outputs of an earlier identification in --out.")
        ] = False,
        progress: Annotated[bool, typer.Option("--progress/--no-progress",
                                               help="Show progress bars.")] = True,
    ) -> None:
        """Identify the rig: designed excitation, log, fit, model file and validation figure.

        Run it first on a new rig (after 'rig calibrate'); pass the fitted.toml it writes to
        'rig run --model' and 'track --model'.
        """
        import numpy as np

        from tcawrist import params as pmod
        from tcawrist.cli import rig as rig_cli
        from tcawrist.cli.identify import (
            OutputError,
            check_outputs,
            print_result,
            write_outputs,
        )
        from tcawrist.cli.progress import progress_callback
        from tcawrist.control.loop import LoopError, run_closed_loop
        from tcawrist.control.openloop import OpenLoopController
        from tcawrist.control.safety import ThermalGuard, ThermalMemory, ThermalMemoryError
        from tcawrist.hardware.emulator import THERM
        from tcawrist.hardware.link import LinkConfig, N100Reader, RigError, RigLink
        from tcawrist.hardware.orientation import Calibration, CalibrationError
        from tcawrist.hardware.rig import RigPlant
        from tcawrist.hardware.runlog import RunLog, RunLogExistsError
        from tcawrist.ident import FitOptions, IdentificationError
        from tcawrist.ident import identify as fit_log
        from tcawrist.ident.excitation import design_excitation
        from tcawrist.ident.logs import read_ident_log
        from tcawrist.model import WristModel
        from tcawrist.sim.integrators import IntegrationError
        from tcawrist.sim.result import LogError

        if not (math.isfinite(rate) and 0.5 <= rate <= 200):
            _fail(f"--rate: must be in 0.5..200 Hz, got {rate}")
        if not (speed > 0 and math.isfinite(speed) and reconnect >= 0 and stale_ms > 0):
            _fail("--speed and --stale-ms must be > 0, --reconnect-s >= 0")
        if not 0 < duty_cap <= 1:
            _fail(f"--duty-cap: must be in (0, 1], got {duty_cap}")
        try:
            start = pmod.load(params)
        except pmod.ParameterError as exc:
            _fail(f"--params: {exc}")
        try:
            cfg = LinkConfig.from_params(start, channels=rig_cli.parse_channels(channels),
                                         duty_cap=duty_cap, boot_wait_s=boot_wait)
            p_cap = float(np.min(cfg.max_power_W)) * duty_cap
            design = design_excitation(
                start, duration, margin, model_error,
                p_cap if max_power is None else min(max_power, p_cap),
                device=THERM, full_power_W=float(np.min(cfg.max_power_W)))
            opts = FitOptions(holdout=holdout, max_gap_periods=max_gap * rate)
        except ValueError as exc:
            _fail(str(exc))
        log_path, toml, report, png = (out / n for n in OUTPUT_NAMES)
        try:
            if out.exists() and not out.is_dir():
                raise OutputError(f"--out: {out} is a file; give a folder")
            if log_path.exists():  # a measurement: never replaced, even with --overwrite
                raise OutputError(f"--out: {log_path} exists: an earlier run's log is never "
                                  f"overwritten; choose another --out")
            check_outputs([("--out (log)", log_path, ".csv"), ("--out (model)", toml, ".toml"),
                           ("--out (report)", report, ".json"),
                           ("--out (figure)", png, ".png")], [], overwrite)
        except OutputError as exc:
            _fail(str(exc))
        try:
            cal = Calibration.load(calibration) if calibration else Calibration()
        except CalibrationError as exc:
            _fail(f"--calibration: {exc}")
        dt = 1.0 / rate
        memory = ThermalMemory(thermal_memory or rig_cli._memory_path(port))
        guard = ThermalGuard(start, dt)
        try:
            warm = memory.recall(guard)
        except ThermalMemoryError as exc:
            _fail(str(exc))
        T_amb = start.environment.ambient_C
        if warm is not None and float(np.max(warm)) > T_amb + 1.0:
            wait = design.time_constant_s * math.log((float(np.max(warm)) - T_amb) / 1.0)
            _fail(f"the TCAs may still be warm ({float(np.max(warm)):.1f} °C estimated after the "
                  f"last run); identification starts from thermal rest: wait about "
                  f"{wait:.0f} s and run again")
        typer.echo(f"excitation: raised sines of {', '.join(f'{p:.0f}' for p in design.periods_s)}"
                   f" s, 0..{', '.join(f'{a:.2f}' for a in design.amplitudes_W)} W, "
                   f"{design.duration_s:g} s; predicted peak "
                   f"{max(design.peak_temperature_C):.0f} °C (limit {design.limit_C:g} °C)")
        ctrl = OpenLoopController(design.powers, dt)
        meta = {"command": "rig identify", "port": port, "params": start.name,
                "excitation": design.to_dict(), "rate_Hz": rate, "time_scale": speed,
                "calibration": str(calibration) if calibration else None}
        imu = None
        res = None
        try:
            with RigLink(port, cfg) as link:
                if imu_port:
                    imu = N100Reader(imu_port, imu_baud)
                    imu.open()
                plant = RigPlant(link, cal, dt, time_scale=speed, stale_s=stale_ms / 1e3,
                                 reconnect_s=reconnect, imu=imu, model=WristModel(start))
                try:
                    log_cm = RunLog(log_path, meta=meta)
                except RunLogExistsError as exc:
                    _fail(str(exc))
                with log_cm as log, progress_callback("rig identify", unit="s of rig time",
                                                      enabled=progress) as cb:
                    try:
                        res = run_closed_loop(ctrl, plant, _Hold(design.duration_s),
                                              design.duration_s, guard=guard,
                                              observers=[log, _Progress(cb, design.duration_s)],
                                              memory=memory, meta=meta)
                    except (LoopError, ThermalMemoryError) as exc:
                        _fail(str(exc), EXIT_FAULT)
                timing = plant.timing()
        except RigError as exc:
            _fail(str(exc), EXIT_FAULT)
        finally:
            if imu is not None:
                imu.close()
        assert res is not None
        if not res.completed:
            _fail(f"the excitation ended early ({res.stop_reason}); the log {log_path} is kept "
                  f"for inspection, nothing was fitted", EXIT_FAULT)
        est_max = float(np.max(res.temperature_estimate))
        typer.echo(f"ran {res.t[-1]:g} s: guard estimate max {est_max:.1f} °C, "
                   f"{res.guard_clips} guard clips, {timing.deadline_misses} deadline misses")
        try:
            data = read_ident_log(log_path)
            with progress_callback("fitting", unit="Gauss-Newton iterations (limit)",
                                   enabled=progress) as cb:
                fitted = fit_log(data, start, fit=fit, fix=fix, options=opts, on_progress=cb)
        except (LogError, IdentificationError) as exc:
            _fail(f"{exc} (the log {log_path} is kept)", EXIT_FAULT)
        except (FloatingPointError, IntegrationError) as exc:
            _fail(f"{log_path}: {exc}", EXIT_FAULT)
        extra = {"excitation": design.to_dict(), "guard_estimate_max_C": est_max,
                 "guard_clips": res.guard_clips, "timing": timing.to_dict()}
        try:
            write_outputs(fitted, log_path.name, start, toml, report, png, extra)
        except OSError as exc:
            _fail(f"could not write the outputs ({exc}); the log {log_path} is kept",
                  EXIT_FAULT)
        print_result(fitted, log_path.name)
        typer.echo(f"wrote {log_path}, {toml}, {report}, {png}; use it with "
                   f"'tcawrist rig run --model {toml}' or 'tcawrist track --model {toml}'")
