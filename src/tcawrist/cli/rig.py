"""`tcawrist rig`: the physical rig (emulate, calibrate, run).

Heavy imports live inside the commands so that ``tcawrist --help`` stays instant. The
module also runs on its own (``python -m tcawrist.cli.rig emulate ...``), which the
tests use to start the emulator in a subprocess.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register", "make_app", "parse_channels", "parse_fan_channels", "parse_fan_duty"]

EXIT_FAULT = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

#: Bounds of the rig options (docs/hardware.md, "rig run options and their bounds").
STALE_MS_RANGE = (1.0, 2000.0)
RECONNECT_S_RANGE = (0.0, 60.0)
BOOT_WAIT_S_RANGE = (0.0, 60.0)
SPEED_RANGE = (0.01, 100.0)
RATE_HZ_RANGE = (0.5, 200.0)
IMU_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
#: Largest relative difference between --speed and the device clock's measured rate.
SPEED_TOLERANCE = 0.3
#: Host wall time over which the device clock's rate is measured before a run (s).
SPEED_PROBE_S = 0.6
#: Fan channels by placement when --fan-channels is not given (Timer 3: D5, D2, D3).
DEFAULT_FAN_CHANNELS = {"per_tca": (3, 4, 5), "shared": (3,)}
#: Modules an arm rig can have: one N100 per module on the Mega's Serial1-3.
MAX_ARM_MODULES = 3
FAN_MAX_RPM_RANGE = (100.0, 60000.0)


def _in(name: str, value: float, lo: float, hi: float, unit: str = "") -> None:
    """``lo <= value <= hi`` and finite, else a one-line error naming the option."""
    if not (math.isfinite(value) and lo <= value <= hi):
        _fail(f"{name}: must be in [{lo:g}, {hi:g}]{unit}, got {value:g}")


def _check_speed(link: Any, speed: float, wait_s: float = SPEED_PROBE_S) -> float | None:
    """The device clock's rate against the wall clock; refuse a run if it is not ``speed``.

    A real board runs at 1; ``rig emulate --speed S`` at S. Measured from the telemetry time
    stamps over ``wait_s`` of host time (None if the device sent too little telemetry).
    """
    import time

    end = time.monotonic() + wait_s / max(1.0, min(speed, 4.0)) + wait_s
    got = None
    while time.monotonic() < end:
        got = link.device_time_ratio()
        if got is not None and got[1] >= wait_s:
            break
        time.sleep(0.02)
    if got is None or got[1] < 0.2:
        return None
    ratio = got[0]
    if abs(ratio - speed) > SPEED_TOLERANCE * speed:
        hint = (f"an emulator started with --speed {ratio:.3g}? pass --speed {ratio:.3g}"
                if abs(ratio - 1.0) > SPEED_TOLERANCE else
                "a real board runs in real time: drop --speed (or pass --speed 1)")
        _fail(f"--speed {speed:g}: the device's clock runs {ratio:.3g}x the wall clock (its "
              f"telemetry time over {got[1]:.2f} s); {hint}")
    return ratio


#: EmulatorConfig fields named in its errors -> the `rig emulate` options that set them
_EMULATOR_OPTIONS = {
    "speed": "--speed", "drop_fraction": "--drop", "corrupt_fraction": "--corrupt",
    "delay_s": "--delay-ms", "boot_delay_s": "--boot-delay",
    "replug_downtime_s": "--replug-downtime", "settle_s": "--settle",
    "fan_channels": "--fan-channels", "fan_max_rpm": "--fan-max-rpm",
    "fan_stall_after_s": "--fan-stall-after", "fan_stall_index": "--fan-stall",
    "arm": "--arm", "therm": "--therm",
}


def _emulator_error(msg: str) -> str:
    """An emulator configuration error worded with the option the user gave."""
    m = re.match(r"(?:EmulatorConfig\.)?([a-z_]+)(\b.*)", msg, re.S)
    if m and m.group(1) in _EMULATOR_OPTIONS:
        return _EMULATOR_OPTIONS[m.group(1)] + m.group(2)
    return msg


def _fail(msg: str, code: int = EXIT_USAGE) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def parse_channels(text: str, n: int = 3) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``: the firmware channels of TCA 1, 2, 3 (``n = 3N`` for
    an arm of N modules, module-major)."""
    what = "three" if n == 3 else str(n)
    try:
        ch = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--channels: expected {what} integers like "
                         f"{','.join(map(str, range(n)))}, got {text!r}") from None
    if len(ch) != n or len(set(ch)) != n or not all(0 <= c < 12 for c in ch):
        raise ValueError(f"--channels: need {what} distinct channels in 0..11, got {text!r}")
    return ch


def parse_fan_channels(text: str, count: int | None = None) -> tuple[int, ...]:
    """``"3,4,5"`` -> ``(3, 4, 5)``: the firmware channels of fan 1, 2, ... (one or three;
    ``count``: the number the parameter set's ``[fan]`` section says)."""
    try:
        ch = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--fan-channels: expected integers like 3,4,5, got {text!r}"
                         ) from None
    if count is not None and len(ch) != count:
        raise ValueError(f"--fan-channels: the [fan] section has {count} fan(s) "
                         f"({'per_tca' if count == 3 else 'shared'}), got {len(ch)} channel(s) "
                         f"in {text!r}")
    if len(ch) not in (1, 3):
        raise ValueError(f"--fan-channels: one (shared) or three (one per TCA) channels, got "
                         f"{text!r}")
    if not all(0 <= c < 12 for c in ch):
        raise ValueError(f"--fan-channels: channels are 0..11, got {text!r}")
    return ch


def parse_fan_duty(text: str, count: int) -> tuple[float, ...]:
    """``"0.5"`` (every fan) or ``"1,0.5,0"`` (per fan) -> duties in [0, 1]."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--fan-duty: expected a duty in [0, 1] or one per fan, got "
                         f"{text!r}") from None
    if len(v) == 1:
        v = v * count
    if len(v) != count or not all(math.isfinite(x) and 0 <= x <= 1 for x in v):
        raise ValueError(f"--fan-duty: need 1 or {count} duties in [0, 1], got {text!r}")
    return tuple(v)


def _link_config(p: Any, channels: str, duty_cap: float, boot_wait: float,
                 fan_channels: tuple[int, ...] = ()) -> Any:
    """The link configuration of a wrist rig with parameter set ``p``."""
    from tcawrist.hardware.link import LinkConfig

    try:
        return LinkConfig.from_params(p, channels=parse_channels(channels), duty_cap=duty_cap,
                                      boot_wait_s=boot_wait, fan_channels=fan_channels)
    except ValueError as exc:
        _fail(str(exc))


def _load_rig_arm(text: str) -> Any:
    """The arm of ``--arm`` (a preset or file), at most :data:`MAX_ARM_MODULES` modules."""
    from tcawrist.arm_params import ParameterError, arm_presets, load_arm

    if not text.strip():
        _fail(f"--arm: empty; give an arm preset ({', '.join(arm_presets())}) or a TOML file")
    try:
        a = load_arm(text)
    except (ParameterError, OSError) as exc:
        _fail(f"--arm: {exc}")
    if a.n_modules > MAX_ARM_MODULES:
        _fail(f"--arm: {text} has {a.n_modules} modules; a rig reads at most "
              f"{MAX_ARM_MODULES} IMUs (the Mega's Serial1-3, docs/hardware.md)")
    return a


def _rig_fans(model: str, fan: Any, fan_channels: str | None, fan_duty: str | None,
              tach: bool) -> tuple[tuple[int, ...], Any]:
    """The fans of ``rig run``: their channels and :class:`FanOptions` (none without a
    ``[fan]`` section, ``fan``, in ``--model``): inputs of the loop, or held at
    ``--fan-duty``."""
    from tcawrist.hardware.rig import FanOptions

    if fan is None:
        if fan_channels is not None or fan_duty is not None or not tach:
            _fail(f"--fan-channels/--fan-duty/--no-fan-tach: --model {model} has no [fan] "
                  f"section, which says how many fans the rig has (docs/fans.md); add one or "
                  f"drop the fan options")
        return (), None
    try:
        chans = (parse_fan_channels(fan_channels, fan.count) if fan_channels is not None
                 else DEFAULT_FAN_CHANNELS[fan.placement.value])
        hold = parse_fan_duty(fan_duty, fan.count) if fan_duty is not None else None
        return chans, FanOptions(hold=hold, tach=tach)
    except ValueError as exc:
        _fail(str(exc))


def make_app() -> typer.Typer:
    """The ``rig`` sub-application."""
    from tcawrist.cli.boundary import ErrorBoundary

    rig = typer.Typer(help="The physical rig: emulate it, calibrate the IMU, run a "
                      "controller on it (docs/hardware.md).", no_args_is_help=True,
                      cls=ErrorBoundary, pretty_exceptions_enable=False)

    @rig.command()
    def emulate(
        speed: Annotated[float, typer.Option(
            "--speed", help="Emulated seconds per wall second (1 = real time).")] = 1.0,
        params: Annotated[str, typer.Option("--params", help="Twin parameters.")] = "twin",
        link: Annotated[str | None, typer.Option(
            "--link", help="Keep a symlink at this path pointing at the pty.")] = None,
        drop: Annotated[float, typer.Option(
            "--drop", help="Fraction of frames lost in each direction.")] = 0.0,
        corrupt: Annotated[float, typer.Option(
            "--corrupt", help="Fraction of bytes with a flipped bit, each direction.")] = 0.0,
        delay_ms: Annotated[float, typer.Option(
            "--delay-ms", help="Extra latency of every device frame (emulated ms).")] = 0.0,
        die_after: Annotated[float | None, typer.Option(
            "--die-after", help="Vanish after this many emulated seconds.")] = None,
        replug_after: Annotated[float | None, typer.Option(
            "--replug-after", help="Unplug after this many emulated s, come back on a new "
            "pty (use with --link).")] = None,
        replug_downtime: Annotated[float, typer.Option(
            "--replug-downtime", help="Emulated seconds unplugged.")] = 1.0,
        reboot_after: Annotated[float | None, typer.Option(
            "--reboot-after", help="The MCU resets (hardware watchdog) after this many "
            "emulated s; the port stays.")] = None,
        imu_stall_after: Annotated[float | None, typer.Option(
            "--imu-stall-after", help="The IMU stops after this many emulated s.")] = None,
        silent: Annotated[bool, typer.Option(
            "--silent", help="Answer nothing (no-handshake tests).")] = False,
        no_dtr_reset: Annotated[bool, typer.Option(
            "--no-dtr-reset", help="Opening the port does not reboot the board.")] = False,
        boot_delay: Annotated[float, typer.Option(
            "--boot-delay", help="Bootloader time after the DTR reset (emulated s).")] = 0.3,
        protocol_version: Annotated[int, typer.Option(
            "--protocol-version", help="Protocol version to announce.")] = 1,
        mount_yaw: Annotated[float, typer.Option(
            "--mount-yaw-deg", help="IMU turned about the plate normal, deg.")] = 0.0,
        heading: Annotated[float, typer.Option(
            "--heading-deg", help="Heading of the base in the IMU world, deg.")] = 0.0,
        base_tilt: Annotated[float, typer.Option(
            "--base-tilt-deg", help="Tilt of the base about world x, deg.")] = 0.0,
        imu_noise: Annotated[float, typer.Option(
            "--imu-noise-deg", help="IMU noise on each top-view component, deg.")] = 0.0,
        settle: Annotated[float, typer.Option(
            "--settle", help="Let the twin settle at zero power first (emulated s).")] = 0.0,
        imu_pty: Annotated[bool, typer.Option(
            "--imu-pty", help="Serve the N100 on a second pty (printed second).")] = False,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the fault injection.")] = 0,
        trace: Annotated[Path | None, typer.Option(
            "--trace", help="JSON-lines trace of received frames and applied duty.")] = None,
        therm: Annotated[list[str], typer.Option(
            "--therm", help="A worst case of the device thermal limit other than the "
            "firmware's default, key=value (c_min_J_per_K, lambda_min_W_per_K, ...), as a "
            "firmware built with -DTHERM_... for a measured rig; repeat for several.")
        ] = [],  # noqa: B006
        fan_channels: Annotated[str | None, typer.Option(
            "--fan-channels", help="Channels with a 4-pin fan wired, in the order of the TCAs "
            "they cool: three (one per TCA, e.g. 3,4,5) or one (shared); the fan model is "
            "--params' \\[fan] section or its defaults.")] = None,
        fan_max_rpm: Annotated[float, typer.Option(
            "--fan-max-rpm", help="Tachometer reading of a fan at full speed (rpm).")] = 3000.0,
        fan_stall_after: Annotated[float | None, typer.Option(
            "--fan-stall-after", help="A fan stalls after this many emulated s (no airflow, "
            "tach 0).")] = None,
        fan_stall: Annotated[int | None, typer.Option(
            "--fan-stall", help="Which fan stalls at --fan-stall-after (1 = the first of "
            "--fan-channels, the default).")] = None,
        arm: Annotated[str | None, typer.Option(
            "--arm", help="Emulate an arm rig (preset or TOML, at most 3 modules): 3N "
            "channels, one IMU per module (Serial1-3).")] = None,
        arm_plant: Annotated[str, typer.Option(
            "--arm-plant", help="With --arm: twin (the arm with per-module twin effects, as "
            "'arm track') or nominal (the arm itself).")] = "twin",
    ) -> None:
        """Serve the firmware protocol on a pseudo-terminal with the digital twin behind it.

        Prints the pty path (and the IMU pty path with --imu-pty) on stdout, then runs
        until killed or --die-after.
        """
        from tcawrist import params as pmod
        from tcawrist.cli.outputs import OutputError, check_outputs
        from tcawrist.hardware.emulator import EmulatorConfig, serve

        try:
            pmod.load(params)
        except pmod.ParameterError as exc:
            _fail(f"--params: {exc}")
        for name, v in (("--delay-ms", delay_ms), ("--boot-delay", boot_delay),
                        ("--replug-downtime", replug_downtime), ("--settle", settle)):
            _in(name, v, 0.0, 3600.0, " (emulated s or ms)")
        for name, v in (("--mount-yaw-deg", mount_yaw), ("--heading-deg", heading),
                        ("--base-tilt-deg", base_tilt)):
            _in(name, v, -360.0, 360.0, " deg")
        _in("--imu-noise-deg", imu_noise, 0.0, 90.0, " deg")
        _in("--fan-max-rpm", fan_max_rpm, *FAN_MAX_RPM_RANGE, " rpm")
        if fan_stall_after is not None:
            _in("--fan-stall-after", fan_stall_after, 0.0, 1e6, " (emulated s)")
        try:
            fans = parse_fan_channels(fan_channels) if fan_channels is not None else ()
            if fans and arm is None:  # the firmware's FAN_ALLOWED_MASK, beside TCAs 0-2
                from tcawrist.hardware.link import check_fan_channels

                check_fan_channels(fans, (0, 1, 2))
        except ValueError as exc:
            _fail(str(exc))
        if fan_stall is not None and not fans:
            _fail("--fan-stall: needs --fan-channels (the fans that can stall)")
        if fan_stall_after is not None and not fans:
            _fail("--fan-stall-after: needs --fan-channels (the fans that can stall)")
        arm_twin_p = None
        if arm is not None:
            if arm_plant not in ("twin", "nominal"):
                _fail(f"--arm-plant: expected twin or nominal, got {arm_plant!r}")
            if fans or imu_pty:
                _fail("--arm: no --fan-channels and no --imu-pty with an arm (its IMUs are "
                      "on the Mega's Serial1-3)")
            if params != "twin":
                _fail(f"--params: with --arm the arm file ({arm}) is the emulated rig "
                      f"(--arm-plant twin or nominal); drop --params")
            arm_twin_p = _load_rig_arm(arm)
            if arm_plant == "twin":
                from tcawrist.experiments.arm import arm_twin

                arm_twin_p = arm_twin(arm_twin_p)
        elif arm_plant != "twin":
            _fail("--arm-plant: only with --arm")
        if fan_stall is not None and not 1 <= fan_stall <= len(fans):
            _fail(f"--fan-stall: a fan of --fan-channels, 1..{len(fans)}, got {fan_stall}")
        if fan_stall is not None and fan_stall_after is None:
            _fail("--fan-stall: says which fan stalls at --fan-stall-after; give "
                  "--fan-stall-after too")
        if not 0 <= protocol_version <= 255:
            _fail(f"--protocol-version: must be in 0..255, got {protocol_version}")
        try:
            if trace is not None:  # a new file: an existing one (a result?) is never touched
                check_outputs([(trace, "--trace")], overwrite=False)
            if link is not None:  # replaces an old symlink, never a file
                if Path(link).exists() and not Path(link).is_symlink():
                    _fail(f"--link: {link} exists and is not a symlink; choose a new path")
                check_outputs([(Path(link), "--link")], overwrite=True)
        except OutputError as exc:
            _fail(str(exc))
        from tcawrist.cli.track import parse_options

        try:
            therm_opts = tuple(parse_options(therm).items())
        except ValueError as exc:
            _fail(str(exc).replace("--option", "--therm"))
        try:
            cfg = EmulatorConfig(
                therm=therm_opts, speed=speed, params=params, link_path=link, drop_fraction=drop,
                corrupt_fraction=corrupt, delay_s=delay_ms / 1e3, die_after_s=die_after,
                replug_after_s=replug_after, replug_downtime_s=replug_downtime,
                reboot_after_s=reboot_after,
                imu_stall_after_s=imu_stall_after, silent=silent,
                dtr_reset=not no_dtr_reset, boot_delay_s=boot_delay,
                protocol_version=protocol_version, mount_yaw_deg=mount_yaw,
                base_heading_deg=heading, base_tilt_deg=base_tilt, imu_noise_deg=imu_noise,
                settle_s=settle, imu_pty=imu_pty, seed=seed,
                trace_path=str(trace) if trace else None, fan_channels=fans,
                fan_max_rpm=fan_max_rpm, fan_stall_after_s=fan_stall_after,
                fan_stall_index=(fan_stall or 1) - 1 if fans else 0, arm=arm_twin_p)
        except ValueError as exc:
            _fail(_emulator_error(str(exc)))
        try:
            raise typer.Exit(serve(cfg))
        except KeyboardInterrupt:
            raise typer.Exit(0) from None
        except ValueError as exc:  # the emulated rig refused its configuration
            _fail(_emulator_error(str(exc)))

    @rig.command()
    def calibrate(
        port: Annotated[str, typer.Option("--port", help="The Mega's serial port.")],
        out: Annotated[Path, typer.Option("--out", help="Calibration file (.toml/.json).")
                       ] = Path("calib.toml"),
        seconds: Annotated[float, typer.Option(
            "--seconds", help="How long to record the rest pose (s).")] = 3.0,
        mount_yaw: Annotated[float | None, typer.Option(
            "--mount-yaw-deg", help="Known IMU yaw on the plate, deg (else identified "
            "with --probe-power, else 0).")] = None,
        probe_power: Annotated[float, typer.Option(
            "--probe-power", help="Identify the mounting yaw: heat TCA 1 with this power (W; "
            "0 = do not).")] = 0.0,
        probe_time: Annotated[float, typer.Option(
            "--probe-time", help="How long to heat TCA 1 (s).")] = 10.0,
        imu_port: Annotated[str | None, typer.Option(
            "--imu-port", help="N100 on its own serial adapter.")] = None,
        imu_baud: Annotated[int, typer.Option("--imu-baud", help="N100 baud rate.")] = 115200,
        params: Annotated[str, typer.Option("--params", help="Rig parameters (R, V).")
                          ] = "paper",
        channels: Annotated[str, typer.Option("--channels", help="Channels of TCA 1,2,3.")
                            ] = "0,1,2",
        speed: Annotated[float, typer.Option(
            "--speed", help="Only against 'rig emulate --speed': its time scale.")] = 1.0,
        boot_wait: Annotated[float, typer.Option(
            "--boot-wait", help="Wait for the boot HELLO_REPLY (s).")] = 3.0,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace an existing calibration file.")] = False,
        arm: Annotated[str | None, typer.Option(
            "--arm", help="Calibrate the N IMUs of this arm (preset or TOML) at its rest "
            "pose; --mount-yaw-deg applies to every IMU.")] = None,
    ) -> None:
        """Record the rest pose at zero power (and optionally the mounting yaw); with --arm,
        of every module's IMU."""
        import time

        import numpy as np

        from tcawrist.cli.outputs import OutputError, Staged, check_outputs
        from tcawrist.hardware.link import N100Reader, RigError, RigLink
        from tcawrist.hardware.orientation import (
            Calibration,
            CalibrationError,
            average_quaternion,
            save_calibrations,
        )

        arm_p = _load_rig_arm(arm) if arm is not None else None
        n_imu = 1 if arm_p is None else arm_p.n_modules
        if arm_p is not None:
            if imu_port:
                _fail("--imu-port: an arm's IMUs are read by the firmware (Serial1-3); drop "
                      "--imu-port")
            if probe_power:
                _fail("--probe-power: identifies one wrist's IMU yaw; for an arm give "
                      "--mount-yaw-deg (the IMUs' x axis against phi = 0 of their plates) "
                      "or edit each [[imu]]'s mount_quaternion")
            if params != "paper":
                _fail(f"--params: with --arm the arm file ({arm}) gives the rig's "
                      f"resistances and supply; drop --params")
        _in("--seconds", seconds, 0.1, 600.0, " s")
        if mount_yaw is not None:
            _in("--mount-yaw-deg", mount_yaw, -360.0, 360.0, " deg")
        _in("--probe-time", probe_time, 0.1, 120.0, " s")
        _in("--speed", speed, *SPEED_RANGE)
        _in("--boot-wait", boot_wait, *BOOT_WAIT_S_RANGE, " s")
        if imu_baud not in IMU_BAUDS:
            _fail(f"--imu-baud: expected one of {', '.join(map(str, IMU_BAUDS))}, got "
                  f"{imu_baud}")
        if out.suffix not in (".toml", ".json"):
            _fail(f"--out: calibration files end in .toml or .json, got {out}")
        try:
            check_outputs([(out, "--out")], overwrite=overwrite,
                          inputs=[x for x in (Path(params), Path(arm) if arm else None)
                                  if x is not None and x.is_file()])
        except OutputError as exc:
            _fail(str(exc))
        if arm_p is not None:
            from tcawrist.hardware.link import LinkConfig

            try:
                chans = (tuple(range(3 * n_imu)) if channels == "0,1,2"
                         else parse_channels(channels, 3 * n_imu))
                cfg = LinkConfig.from_arm(arm_p, channels=chans, duty_cap=0.8,
                                          boot_wait_s=boot_wait)
            except ValueError as exc:
                _fail(str(exc))
        else:
            from tcawrist.cli.track import load_params_option

            cfg = _link_config(load_params_option(params, "--params"), channels, 0.8,
                               boot_wait)
        _in("--probe-power", probe_power, 0.0, float(min(cfg.max_power_W) * 0.8),
            " W (0 to the capped P_max)")
        imu = None
        try:
            with RigLink(port, cfg) as link:
                if imu_port:
                    imu = N100Reader(imu_port, imu_baud)
                    imu.open()

                def sample() -> Any:
                    """The IMUs' quaternions now (one per module), None if one is stale."""
                    if imu is not None:
                        a, _ = imu.latest()
                        return None if a is None else [a.quaternion]
                    tel, _ = link.latest()
                    if tel is None or tel.imu_age_ms == 0xFFFF or tel.imu_age_ms > 100:
                        return None
                    qs = [tel.quaternion]
                    if n_imu > 1:
                        it, _ = link.latest_imus()
                        for m in range(1, n_imu):
                            if it is None or m not in it.indices:
                                return None
                            k = it.indices.index(m)
                            if it.ages_ms[k] > 100:
                                return None
                            qs.append(it.quaternions[k])
                    return qs

                def record(dur: float, powers: Any, what: str) -> np.ndarray:
                    from tcawrist.cli.progress import progress_callback

                    t0 = time.monotonic()
                    qs, end = [], t0 + dur / speed
                    with progress_callback(what, unit="s",
                                           enabled=dur / speed > 2) as cb:
                        while time.monotonic() < end:
                            link.set_powers(powers)
                            q = sample()
                            if q is not None:
                                qs.append(q)
                            if cb is not None:
                                cb(min(dur, (time.monotonic() - t0) * speed), dur)
                            time.sleep(0.05 / speed)
                    if len(qs) < 5:
                        raise RigError("calibrate: fewer than 5 IMU samples: the IMU is stale "
                                       "(check the N100 wiring and baud rate)")
                    return np.asarray(qs)

                typer.echo(f"recording the rest pose at zero power for {seconds:g} s ...")
                qs = record(seconds, np.zeros(3 * n_imu), "rest pose")
                cals = []
                for i in range(n_imu):
                    rest, spread = average_quaternion(qs[:, i])
                    cals.append(Calibration(
                        tuple(rest), samples=len(qs), rest_spread_deg=math.degrees(spread),
                        note=f"rig calibrate on {port}, {time.strftime('%F %T')}"
                             + (f", {arm_p.name} module {i + 1}" if arm_p is not None else "")))
                cal = cals[0]
                yaw = 0.0 if mount_yaw is None else mount_yaw
                if mount_yaw is None and probe_power > 0:
                    typer.echo(f"heating TCA 1 with {probe_power:g} W for {probe_time:g} s to "
                               f"find the mounting yaw ...")
                    qh = record(probe_time, np.array([probe_power, 0.0, 0.0]), "heating TCA 1")
                    link.set_powers(np.zeros(3))
                    th, ph = Calibration(tuple(rest)).pose(qh[-1][0])
                    if th < math.radians(0.5):
                        raise RigError(f"calibrate: heating TCA 1 bent the wrist by only "
                                       f"{math.degrees(th):.2f}° (< 0.5°); raise --probe-power "
                                       f"or --probe-time, or check the TCA wiring")
                    # heating TCA 1 bends toward phi = 90° in plate axes
                    yaw = (90.0 - math.degrees(ph) + 180.0) % 360.0 - 180.0
                    typer.echo(f"TCA 1 bent {math.degrees(th):.2f}° toward "
                               f"{math.degrees(ph):.1f}° in IMU axes: mounting yaw "
                               f"{yaw:.1f}°")
                cals = [c.replace_mount_yaw(yaw) for c in cals]
                cal = cals[0]
        except (RigError, CalibrationError) as exc:
            _fail(str(exc), EXIT_FAULT)
        finally:
            if imu is not None:
                imu.close()
        with Staged([out], overwrite=overwrite) as st:
            if arm_p is None:
                cal.save(st.path(out))
            else:
                save_calibrations(cals, st.path(out))
        for i, c in enumerate(cals):
            who = f"IMU {i + 1}: " if arm_p is not None else ""
            last = f"; wrote {out}" if i == len(cals) - 1 else ""
            typer.echo(f"{who}rest quaternion {np.round(c.rest_quaternion, 5).tolist()} from "
                       f"{c.samples} samples (spread {c.rest_spread_deg:.3f}°), mounting yaw "
                       f"{c.mount_yaw_deg:.1f}°{last}")

    @rig.command()
    def run(
        port: Annotated[str, typer.Option("--port", help="The Mega's serial port.")],
        controller: Annotated[str, typer.Option("--controller", help="pid or nmpc.")] = "pid",
        trajectory: Annotated[str, typer.Option(
            "--trajectory", help="circle, square, star, steps, sweep or bandwidth.")
        ] = "circle",
        duration: Annotated[float | None, typer.Option(
            "--duration", help="Run length in s (default: the trajectory's).")] = None,
        rate: Annotated[float, typer.Option("--rate", help="Control rate (Hz).")] = 10.0,
        calibration: Annotated[Path | None, typer.Option(
            "--calibration", help="IMU calibration file from 'rig calibrate'.")] = None,
        out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("runs/rig"),
        imu_port: Annotated[str | None, typer.Option(
            "--imu-port", help="N100 on its own serial adapter instead of the Mega's "
            "Serial1.")] = None,
        imu_baud: Annotated[int, typer.Option("--imu-baud", help="N100 baud rate.")] = 115200,
        model: Annotated[str, typer.Option(
            "--model", help="Controller's model parameters (preset or TOML).")] = "paper",
        channels: Annotated[str, typer.Option("--channels", help="Channels of TCA 1,2,3.")
                            ] = "0,1,2",
        duty_cap: Annotated[float, typer.Option(
            "--duty-cap", help="Host duty limit (fraction; the firmware's 0.8 applies too).")
        ] = 0.8,
        option: Annotated[list[str], typer.Option(
            "--option", "-o", help="Trajectory option key=value, e.g. radius_deg=4.")
        ] = [],  # noqa: B006
        reconnect: Annotated[float, typer.Option(
            "--reconnect-s", help="After a lost port, try to reopen it for this long (s); 0 "
            "ends the run at once.")] = 3.0,
        stale_ms: Annotated[float, typer.Option(
            "--stale-ms", help="Largest accepted IMU age (ms).")] = 100.0,
        speed: Annotated[float, typer.Option(
            "--speed", help="Only against 'rig emulate --speed': its time scale.")] = 1.0,
        boot_wait: Annotated[float, typer.Option(
            "--boot-wait", help="Wait for the boot HELLO_REPLY (s).")] = 3.0,
        thermal_memory: Annotated[Path | None, typer.Option(
            "--thermal-memory", help="File where the guard remembers the TCA temperatures "
            "between runs (default: one per port in the cache folder).")] = None,
        live_view: Annotated[bool, typer.Option(
            "--live", help="Show the live view in a window (drawn in its own process: the "
            "loop only queues rows).")] = False,
        therm: Annotated[list[str], typer.Option(
            "--therm", help="A worst case the firmware's thermal limit was built with, other "
            "than its default (key=value as for 'rig emulate --therm'): the host caps each "
            "channel to keep the device's bound below its cut.")] = [],  # noqa: B006
        fan_channels: Annotated[str | None, typer.Option(
            "--fan-channels", help="Channels of fan 1, 2, 3 (--model's \\[fan] section says how "
            "many; default 3,4,5 per TCA, 3 shared).")] = None,
        fan_duty: Annotated[str | None, typer.Option(
            "--fan-duty", help="Hold the fans at this duty for the run, 0..1 (one value or one "
            "per fan), with a heater controller; without it the controller commands them "
            "(pid-paper-fans, pid-tuned-fans, nmpc-fans; any other: fans off).")] = None,
        fan_tach: Annotated[bool, typer.Option(
            "--fan-tach/--no-fan-tach", help="The fans' tachometers are wired: a fan that "
            "reads no rpm at duty >= 0.3 for 2 s counts as stalled (duty 0 in the log).")
        ] = True,
        arm: Annotated[str | None, typer.Option(
            "--arm", help="Run an arm (preset or TOML, at most 3 modules) instead of a wrist: "
            "3N channels (default 0..3N-1, module 1 on 0-2), N IMUs on Serial1-3; the arm's "
            "controllers (pid-paper, pid-tuned, nmpc, nmpc-open-loop) and tip trajectories "
            "(square, circle, ...).")] = None,
        lead_in: Annotated[float | None, typer.Option(
            "--lead-in", help="With --arm: hold the start point first (s; default 20), "
            "excluded from the metrics.")] = None,
    ) -> None:
        """Run a controller on the rig (or an arm with --arm); write a crash-safe CSV log,
        metrics JSON and PNG."""
        import json

        from rich.console import Console
        from rich.live import Live

        from tcawrist.cli.limits import RunLengthError, check_run_length
        from tcawrist.cli.outputs import OutputError, Staged, check_folder, check_outputs
        from tcawrist.cli.track import parse_options
        from tcawrist.control.loop import LoopError, run_closed_loop
        from tcawrist.control.safety import ThermalMemory, ThermalMemoryError
        from tcawrist.experiments.scenario import ControllerKind, make_controller
        from tcawrist.hardware.link import N100Reader, RigError, RigLink
        from tcawrist.hardware.orientation import (
            Calibration,
            CalibrationError,
            load_calibrations,
        )
        from tcawrist.hardware.rig import RigPlant
        from tcawrist.hardware.runlog import RunLog, RunLogExistsError, rig_columns
        from tcawrist.hardware.therm import check_therm

        try:
            device_bound = check_therm(
                {k: float(v) for k, v in parse_options(therm).items()})
        except ValueError as exc:
            _fail(str(exc).replace("--option", "--therm"))
        is_arm = arm is not None
        if is_arm:
            a = _load_rig_arm(arm)
            from tcawrist.experiments.arm import ArmController

            try:
                kind: Any = ArmController.parse(controller)
            except ValueError as exc:
                _fail(f"--controller: {exc}")
            if model != "paper":
                _fail(f"--model: with --arm the arm file ({arm}) is the controller's model; "
                      f"drop --model")
            if imu_port:
                _fail("--imu-port: an arm's IMUs are read by the firmware (Serial1-3); drop "
                      "--imu-port")
            if fan_channels is not None or fan_duty is not None or not fan_tach:
                _fail("--fan-channels/--fan-duty/--no-fan-tach: fans are for one wrist "
                      "(docs/hardware.md, fans); drop them with --arm")
            lead = 20.0 if lead_in is None else lead_in
            _in("--lead-in", lead, 0.0, 3600.0, " s")
        else:
            try:
                kind = ControllerKind.parse(controller)
            except ValueError as exc:
                _fail(f"--controller: {exc}")
            if lead_in is not None:
                _fail("--lead-in: only with --arm (the wrist's references start at once)")
            if fan_duty is not None and kind.drives_fans:
                _fail(f"--fan-duty: holds the fans at a fixed duty, but '{kind.value}' "
                      f"drives them; drop --fan-duty (or choose a heater controller)")
        _in("--rate", rate, *RATE_HZ_RANGE, " Hz")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            _fail(f"--duration: must be > 0 s, got {duration}")
        _in("--stale-ms", stale_ms, *STALE_MS_RANGE, " ms (the firmware flags an IMU "
            "frame older than 100 ms as stale)")
        _in("--reconnect-s", reconnect, *RECONNECT_S_RANGE, " s")
        _in("--speed", speed, *SPEED_RANGE)
        _in("--boot-wait", boot_wait, *BOOT_WAIT_S_RANGE, " s")
        if imu_baud not in IMU_BAUDS:
            _fail(f"--imu-baud: expected one of {', '.join(map(str, IMU_BAUDS))}, got "
                  f"{imu_baud}")
        if is_arm:
            from tcawrist.control.arm_references import ARM_TRAJECTORIES

            if trajectory not in ARM_TRAJECTORIES:
                _fail(f"--trajectory: an arm follows one of {', '.join(ARM_TRAJECTORIES)}, "
                      f"got {trajectory!r}")
        try:
            opts = parse_options(option)
        except (ValueError, TypeError) as exc:
            _fail(str(exc))
        try:
            if is_arm:
                from tcawrist.control.arm_references import make_arm_reference

                ref = make_arm_reference(trajectory, a, lead_in_s=lead, **opts)
            else:
                from tcawrist.control.references import make_reference

                ref = make_reference(trajectory, **opts)
        except (ValueError, TypeError) as exc:
            msg = str(exc)
            _fail(msg if msg.startswith("--") or not opts else f"--option: {msg}")
        dur = ref.duration if duration is None else duration
        dt = 1.0 / rate
        family = (("nmpc" if kind.value.startswith("nmpc") else "pid") if is_arm
                  else kind.family)
        try:
            check_run_length(dur, dt, kind=family, dt_option="--rate")
        except RunLengthError as exc:
            _fail(str(exc))
        if calibration is not None and not calibration.is_file():
            _fail(f"--calibration: {calibration} is "
                  + ("a folder" if calibration.is_dir() else "not a file")
                  + "; give the file written by 'tcawrist rig calibrate'")
        n_mod = a.n_modules if is_arm else 1
        try:
            if is_arm:
                cal: Any = load_calibrations(calibration, n_mod) if calibration else None
            else:
                cal = Calibration.load(calibration) if calibration else None
        except CalibrationError as exc:
            _fail(f"--calibration: {exc}")
        except (UnicodeDecodeError, ValueError) as exc:
            _fail(f"--calibration: {calibration} is not a calibration file "
                  f"({type(exc).__name__}); give the file written by 'tcawrist rig "
                  f"calibrate'")
        stem = f"rig_{trajectory}_{controller.strip().lower()}"
        log_path, js, png = (out / f"{stem}.csv", out / f"{stem}_metrics.json",
                             out / f"{stem}_top_view.png")
        inputs = [x for x in (calibration, Path(model), Path(arm) if is_arm else None)
                  if x is not None and x.is_file()]
        try:
            check_folder(out)
            # a rig log is a measurement: never replaced (RunLog refuses too)
            check_outputs([(log_path, "--out"), (js, "--out"), (png, "--out")],
                          never_overwrite=True, inputs=inputs)
            if thermal_memory is not None:
                check_outputs([(thermal_memory, "--thermal-memory")], overwrite=True,
                              inputs=inputs)
        except OutputError as exc:
            _fail(str(exc))
        console = Console(stderr=True)
        guard = None
        if is_arm:
            from tcawrist.control.arm_references import reach_check
            from tcawrist.control.arm_safety import ArmThermalGuard
            from tcawrist.experiments.arm import ArmScenario
            from tcawrist.hardware.link import LinkConfig
            from tcawrist.model.arm import ArmModel

            fan_chans, fan_opts = (), None
            try:
                chans = (tuple(range(3 * n_mod)) if channels == "0,1,2"
                         else parse_channels(channels, 3 * n_mod))
                cfg = LinkConfig.from_arm(a, channels=chans, duty_cap=duty_cap,
                                          boot_wait_s=boot_wait)
            except ValueError as exc:
                _fail(str(exc))
            if cal is None:
                console.print("[yellow]warning[/]: no --calibration: the IMUs' raw "
                              "orientations are taken as the straight arm")
                cal = [Calibration()] * n_mod
            cmodel = ArmModel(a)
            for msg in reach_check(cmodel, ref).messages:
                console.print(f"[bold yellow]warning[/]: arm '{a.name}': {msg}")
            ctrl = ArmScenario(model=a, controller=kind, trajectory=trajectory,
                               lead_in_s=lead, dt_s=dt).make_controller(cmodel)
            guard = ArmThermalGuard(a, dt)
            model_name, t_max = a.name, guard.t_max
        else:
            from tcawrist.cli.track import load_params_option

            mp = load_params_option(model, "--model")
            fan_chans, fan_opts = _rig_fans(model, mp.fan, fan_channels, fan_duty, fan_tach)
            cfg = _link_config(mp, channels, duty_cap, boot_wait, fan_chans)
            if cal is None:
                console.print("[yellow]warning[/]: no --calibration: the IMU's raw "
                              "orientation is taken as the straight pose")
                cal = Calibration()
            from tcawrist.analysis.reach import reachable

            for msg in reachable(mp, {trajectory: ref}).warnings():
                console.print(f"[bold yellow]warning[/]: model '{mp.name}': {msg}")

            if fan_opts is not None and fan_opts.hold is not None:
                import dataclasses

                cparams = dataclasses.replace(mp, fan=None)  # the loop sees the heaters only
            else:
                cparams = mp
            try:
                ctrl = make_controller(kind, cparams, dt)
            except ValueError as exc:
                _fail(f"--controller: {exc}")
            cmodel = ctrl.model
            model_name, t_max = mp.name, mp.supply.max_temperature_C

        imu = None
        code = 0
        delivered: bool | None = None
        try:
            with RigLink(port, cfg) as link:
                fw = ".".join(map(str, link.hello.firmware_version))  # type: ignore[union-attr]
                console.print(f"connected to firmware {fw} on {port} (protocol "
                              f"{link.hello.protocol_version}, cap "  # type: ignore[union-attr]
                              f"{100 * link.cap_duty / 65535:.0f} %)")
                clock = _check_speed(link, speed)
                if clock is None:
                    console.print("[yellow]warning[/]: too little telemetry to check the "
                                  "device clock against --speed")
                if imu_port:
                    imu = N100Reader(imu_port, imu_baud)
                    imu.open()
                plant = RigPlant(link, cal, dt, time_scale=speed, stale_s=stale_ms / 1e3,
                                 reconnect_s=reconnect, imu=imu, model=cmodel,
                                 device_bound=device_bound, fans=fan_opts)
                meta = {"port": port, "imu_port": imu_port, "controller": controller,
                        "trajectory": trajectory, "options": opts, "rate_Hz": rate,
                        "duration_s": dur, "model_params": model_name, "firmware": fw,
                        "calibration": str(calibration) if calibration else None,
                        "time_scale": speed, "device_clock_ratio": clock}
                if fan_chans:
                    meta["fan_channels"] = list(fan_chans)
                    meta["fan_duty"] = (list(fan_opts.hold) if fan_opts.hold is not None
                                        else "loop")
                if is_arm:
                    meta.update({"arm": a.name, "modules": n_mod, "channels": list(cfg.channels),
                                 "metrics_from_s": lead})
                memory = ThermalMemory(thermal_memory or _memory_path(port))
                extra: list[Any] = []
                if live_view:
                    from tcawrist.viz.live import LiveWindow, display_available

                    if is_arm:
                        _fail("--live: the live view draws one wrist; replay an arm run with "
                              "'tcawrist arm show --log LOG'")
                    if not display_available():
                        _fail("--live: no display; replay the run log with tcawrist show "
                              "--log LOG --replay")
                    extra.append(LiveWindow(t_max_C=t_max,
                                            title=f"tcawrist rig run: {log_path.name}"))
                try:
                    log_cm = RunLog(log_path, columns=rig_columns(
                        plant.spec.n_modules, plant.spec.n_channels, plant.telemetry_columns,
                        plant.spec.n_fans), meta=meta)
                except RunLogExistsError as exc:
                    _fail(str(exc))
                with log_cm as log, \
                        Live(console=console, auto_refresh=False, transient=False) as live:
                    # refreshed from the loop, after the powers of the period went out (an
                    # auto-refresh thread would compete for the GIL at the period boundary)
                    status = (_ArmStatusLine(live, dt, dur, rate, n_mod) if is_arm
                              else _StatusLine(live, dt, dur, rate))
                    try:
                        res = run_closed_loop(ctrl, plant, ref, dur,
                                              observers=[log, status, *extra],
                                              memory=memory, meta=meta, guard=guard)
                    except (LoopError, ThermalMemoryError) as exc:
                        _fail(str(exc), EXIT_FAULT)
                console.print()
            delivered = link.shutdown_acked
        except RigError as exc:
            _fail(str(exc), EXIT_FAULT)
        finally:
            if imu is not None:
                imu.close()
        summary = res.summary()
        summary.update(res.diagnostics)  # timing, link counters, rig events
        summary["shutdown_acknowledged"] = delivered
        tm = plant.timing()
        timing = (f"period jitter p50 {1e3 * tm.p50_s:.2f} ms, p99 {1e3 * tm.p99_s:.2f} ms, "
                  f"{tm.deadline_misses} deadline misses")
        if is_arm:
            from tcawrist.control.arm_metrics import arm_metrics, tip_positions
            from tcawrist.viz.arm_plots import plot_tip_top_view

            t0 = lead if res.t[-1] >= lead else 0.0
            am = arm_metrics(res, cmodel, t0)
            summary.pop("metrics", None)
            summary.update({"arm_metrics": am.to_dict(), "arm": a.name, "modules": n_mod,
                            "metrics_from_s": t0})
            tips = tip_positions(cmodel, res.measurement)[:, :2]
            ref_tips = tip_positions(cmodel, res.reference)[:, :2]
            with Staged([js, png]) as st:
                st.path(js).write_text(json.dumps(summary, indent=2, default=str) + "\n")
                plot_tip_top_view(st.path(png), res.t, {f"rig, {kind.value}": tips}, ref_tips,
                                  title=f"rig: {a.name}, {trajectory}, {kind.value} at "
                                        f"{rate:g} Hz ({res.stop_reason})", t_start=t0)
            mods = ", ".join(f"{math.degrees(x.theta_rmse):.2f}" for x in am.modules)
            console.print(f"tip (top view): RMSE {am.tip_rmse_mm:.2f} mm, ME "
                          f"{am.tip_me_mm:.2f} mm from {t0:g} s; θ RMSE per module {mods}° "
                          f"(measured poses); {timing}")
        else:
            from tcawrist.viz.plots import plot_top_view_result

            with Staged([js, png]) as st:
                st.path(js).write_text(json.dumps(summary, indent=2, default=str) + "\n")
                plot_top_view_result(res, st.path(png),
                                     title=f"rig: {trajectory}, {kind.value} at {rate:g} Hz "
                                           f"({res.stop_reason})")
            d = res.metrics.to_dict(degrees=True)
            console.print(f"θ RMSE {d['theta_rmse_deg']:.3f}°, φ RMSE "
                          f"{d['phi_rmse_deg']:.3f}°, top view RMSE "
                          f"{d['topview_rmse_deg']:.3f}° (measured pose); {timing}")
        console.print(f"wrote {log_path}, {js} and {png}")
        if delivered:
            end = "zero power and STOP were commanded and acknowledged by the device"
        else:
            end = ("zero power and STOP could not be delivered (no acknowledgement: the port "
                   "is gone); the firmware's 500 ms command watchdog switches the outputs "
                   "off without the host")
        if not res.completed:
            console.print(f"[red]run ended early[/]: {res.stop_reason}; {end}")
            code = EXIT_INTERRUPTED if res.stop_reason == "interrupted" else EXIT_FAULT
        elif not delivered:
            console.print(f"[yellow]warning[/]: {end}")
        raise typer.Exit(code)

    from tcawrist.cli.rig_identify import add_commands

    add_commands(rig)
    return rig


def _memory_path(port: str) -> Path:
    """Where the guard remembers the TCA temperatures of the rig on ``port``."""
    import re

    from tcawrist.model.compiled import cache_dir

    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", port).strip("_") or "rig"
    return cache_dir() / "rig-thermal" / f"{name}.json"


class _StatusLine:
    """Loop observer: the live status line of a rig run (about 4 times a second)."""

    def __init__(self, live: Any, dt: float, duration: float, rate: float) -> None:
        self.live, self.dt, self.duration = live, dt, duration
        self.every = max(1, int(rate / 4))

    def on_period(self, row: dict[str, Any]) -> None:
        if int(round(row["t_s"] / self.dt)) % self.every:
            return
        self.live.update(
            f"t {row['t_s']:7.1f}/{self.duration:g} s | θ {row['meas_theta_deg']:6.2f}° "
            f"(ref {row['ref_theta_deg']:6.2f}°) φ {row['meas_phi_deg']:6.1f}° "
            f"(ref {row['ref_phi_deg']:6.1f}°) | P "
            f"{row['P1_W']:.2f} {row['P2_W']:.2f} {row['P3_W']:.2f} W | T̂ max "
            f"{max(row['T1_est_C'], row['T2_est_C'], row['T3_est_C']):5.1f} °C | IMU age "
            f"{1e3 * row['imu_age_s']:4.0f} ms | faults 0x{int(row['faults']):02x}"
            f" | lost {int(row['frames_lost'])} | misses "
            f"{int(row['deadline_misses'])}", refresh=True)


class _ArmStatusLine:
    """Loop observer: the live status line of an arm rig run (about 4 times a second)."""

    def __init__(self, live: Any, dt: float, duration: float, rate: float, n: int) -> None:
        self.live, self.dt, self.duration, self.n = live, dt, duration, n
        self.every = max(1, int(rate / 4))

    def on_period(self, row: dict[str, Any]) -> None:
        if int(round(row["t_s"] / self.dt)) % self.every:
            return
        poses = " ".join(f"{row[f'meas_theta{m}_deg']:5.2f}/{row[f'ref_theta{m}_deg']:5.2f}"
                         for m in range(1, self.n + 1))
        t_hat = max(row[f"T{i}_est_C"] for i in range(1, 3 * self.n + 1))
        self.live.update(
            f"t {row['t_s']:7.1f}/{self.duration:g} s | θ (ref) per module {poses}° | "
            f"P max {max(row[f'P{i}_W'] for i in range(1, 3 * self.n + 1)):.2f} W | T̂ max "
            f"{t_hat:5.1f} °C | IMU age {1e3 * row['imu_age_s']:4.0f} ms | faults "
            f"0x{int(row['faults']):02x} | lost {int(row['frames_lost'])} | misses "
            f"{int(row['deadline_misses'])}", refresh=True)


def register(app: typer.Typer) -> None:
    """Add the ``rig`` command group to ``app``."""
    app.add_typer(make_app(), name="rig")


if __name__ == "__main__":  # python -m tcawrist.cli.rig ...
    make_app()(prog_name="tcawrist rig")
