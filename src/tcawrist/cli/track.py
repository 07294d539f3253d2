"""`tcawrist track`: closed-loop trajectory tracking in simulation (NMPC or PID).

Heavy imports live inside the command so that ``tcawrist --help`` stays instant.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register", "parse_load", "parse_options", "LoadError"]

_LOAD = re.compile(r"^\s*([+-]?\d*\.?\d+(?:[eE][-+]?\d+)?)\s*(g|kg)\s*$")


class LoadError(ValueError):
    """A payload string cannot be read."""


def parse_load(text: str) -> float:
    """Payload in kg from ``"50g"``, ``"0.05kg"``, ``"150 g"`` (a unit is required).

    Raises
    ------
    LoadError
        Missing or unknown unit, negative or non-finite value, or more than 1 kg.
    """
    m = _LOAD.match(text)
    if not m:
        raise LoadError(f"--load: cannot read {text!r}; write a mass with its unit, e.g. "
                        f"50g, 150g or 0.05kg")
    kg = float(m.group(1)) * (1e-3 if m.group(2) == "g" else 1.0)
    if not math.isfinite(kg) or kg < 0:
        raise LoadError(f"--load: the payload must be >= 0, got {text!r}")
    if kg > 1.0:
        raise LoadError(f"--load: {text!r} is more than 1 kg; the paper's wrist carries at "
                        f"most 0.2 kg")
    return kg


def parse_options(items: list[str]) -> dict[str, float]:
    """``["radius_deg=4", "period_s=90"]`` -> ``{"radius_deg": 4.0, "period_s": 90.0}``."""
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--option: expected key=value, got {item!r}")
        try:
            out[key] = float(value)
        except ValueError:
            raise ValueError(f"--option {key}: {value!r} is not a number") from None
    return out


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def load_params_option(name: str, option: str) -> Any:
    """The parameter set named by a CLI option (preset or TOML file); a one-line error
    naming ``option`` if it cannot be read."""
    from tcawrist import params

    try:
        return params.load(name)
    except params.ParameterError as exc:
        _fail(f"{option}: {exc}")


#: ``--plant`` value meaning "the digital twin of the controller's model" (Scenario plant=None).
TWIN_OF_MODEL = "twin-of-model"
#: Reference size families of ``--sizes`` (see :data:`tcawrist.experiments.tracking.TRACK_SIZES`).
SIZES = ("calibrated", "paper", "reference")


def register(app: typer.Typer) -> None:
    """Add the ``track`` command to ``app``."""

    @app.command()
    def track(
        trajectory: Annotated[str, typer.Option(
            "--trajectory", help="circle, square, star, steps, sweep or bandwidth.")] = "circle",
        controller: Annotated[str, typer.Option(
            "--controller", help="nmpc (alias of nmpc-adaptive, the best NMPC: it learns the "
            "rig's thermal gain and time constant), nmpc-ekf, nmpc-paper (the paper's NMPC: "
            "open-loop temperature), pid-tuned or pid-paper (alias pid).")
        ] = "nmpc",
        duration: Annotated[float | None, typer.Option(
            "--duration", help="Simulated time after the lead-in in s (default: the "
            "trajectory's duration).")] = None,
        lead_in: Annotated[float, typer.Option(
            "--lead-in", help="Hold the reference's start pose this long first (s); the "
            "metrics exclude it.")] = 30.0,
        load: Annotated[str, typer.Option(
            "--load", help="Payload on the end plate, e.g. 0g, 50g, 0.05kg. From 150 g on, "
            "two TCAs are mounted per side (as in the paper).")] = "0g",
        wind: Annotated[float, typer.Option(
            "--wind", help="Airflow factor on the plant's thermal conductivity (1 = still "
            "air); the controller's model is not told.")] = 1.0,
        plant: Annotated[str, typer.Option(
            "--plant", help=f"Plant parameters: {TWIN_OF_MODEL} (the model's set plus the "
            "twin's unmodelled effects), a preset or a TOML file.")] = TWIN_OF_MODEL,
        model: Annotated[str, typer.Option(
            "--model", help="Controller's model parameters: preset or TOML file (default: "
            "calibrated, the preset that reproduces the paper's behaviour).")] = "calibrated",
        sizes: Annotated[str, typer.Option(
            "--sizes", help="Reference sizes and periods: calibrated (circle 20° radius, "
            "60 s), paper (circle 3°), or reference (the reference's own defaults); -o "
            "overrides.")] = "calibrated",
        out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("runs/track"),
        seed: Annotated[int, typer.Option("--seed", help="Seed of the IMU noise.")] = 0,
        imu_noise: Annotated[float, typer.Option(
            "--imu-noise", help="IMU white-noise std on each top-view component, deg.")] = 0.0,
        method: Annotated[str, typer.Option(
            "--method", help="Plant integrator: adaptive (CVODES) or rk4.")] = "adaptive",
        option: Annotated[list[str], typer.Option(
            "--option", "-o", help="Trajectory option key=value, e.g. radius_deg=4 or "
            "period_s=90; repeat for several.")] = [],  # noqa: B006
        live: Annotated[bool, typer.Option(
            "--live", help="Show the live view (top view, theta/phi, temperatures, powers) in "
            "a window while the run goes; replay later with tcawrist show --log LOG --replay."
        )] = False,
        skip: Annotated[float, typer.Option(
            "--skip", help="Also report metrics from this many seconds after the lead-in on "
            "(after the start transient); must be inside the run.")] = 0.0,
        start: Annotated[str, typer.Option(
            "--start", help="Initial plant state: settled (at rest at its own equilibrium "
            "with the TCAs at ambient, like a rig before a run) or straight.")] = "settled",
        tcas_per_side: Annotated[int | None, typer.Option(
            "--tcas-per-side", help="Override the TCA count per side (default: 1, or 2 from "
            "150 g of load).")] = None,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace existing output files (never the inputs).")] = False,
    ) -> None:
        """Track a reference in closed loop; write a CSV log, metrics JSON and top-view PNG.

        With no options: the paper's circle (20° radius, 60 s) after a 30 s lead-in, NMPC
        with the temperature EKF on the calibrated model, against the model's digital twin.
        """
        import json

        from rich.console import Console
        from rich.table import Table

        from tcawrist.cli.limits import RunLengthError, check_run_length
        from tcawrist.cli.outputs import OutputError, Staged, check_folder, check_outputs

        if trajectory not in ("circle", "square", "star", "steps", "sweep", "bandwidth"):
            _fail(f"--trajectory: expected circle, square, star, steps, sweep or bandwidth, "
                  f"got {trajectory!r}")
        if method not in ("adaptive", "rk4"):
            _fail(f"--method: expected adaptive or rk4, got {method!r}")
        if start not in ("settled", "straight"):
            _fail(f"--start: expected settled or straight, got {start!r}")
        if sizes not in SIZES:
            _fail(f"--sizes: expected {', '.join(SIZES)}, got {sizes!r}")
        if not (math.isfinite(wind) and 0 < wind <= 100):
            _fail(f"--wind: the airflow factor must be in (0, 100], got {wind}")
        if not (math.isfinite(imu_noise) and 0 <= imu_noise <= 90):
            _fail(f"--imu-noise: must be in [0, 90] deg, got {imu_noise}")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            _fail(f"--duration: must be > 0 s, got {duration}")
        if not (math.isfinite(lead_in) and lead_in >= 0):
            _fail(f"--lead-in: must be a finite time >= 0 s, got {lead_in}")
        if not (math.isfinite(skip) and skip >= 0):
            _fail(f"--skip: must be a finite time >= 0 s, got {skip}")
        if tcas_per_side is not None and not 1 <= tcas_per_side <= 8:
            _fail(f"--tcas-per-side: must be in 1..8, got {tcas_per_side}")
        if not 0 <= seed < 2**63:
            _fail(f"--seed: must be in 0..2^63-1, got {seed}")
        try:
            payload = parse_load(load)
            opts = parse_options(option)
        except ValueError as exc:
            _fail(str(exc))
        for key, value in opts.items():
            if not math.isfinite(value):
                _fail(f"--option {key}: must be finite, got {value}")

        from tcawrist.analysis.reach import reachable
        from tcawrist.experiments.scenario import ControllerKind, Scenario, Start
        from tcawrist.experiments.tracking import TRACK_SIZES, track_options
        from tcawrist.sim import ImuModel

        try:
            kind = ControllerKind.parse(controller)
        except ValueError as exc:
            _fail(f"--controller: {exc}")
        name = controller.strip().lower()
        stem = f"track_{trajectory}_{name}"
        log_path = out / f"{stem}.csv"
        js = out / f"{stem}_metrics.json"
        png_path = out / f"{stem}_top_view.png"
        inputs = [Path(x) for x in (model, plant) if Path(x).is_file()]
        try:
            check_folder(out)
            check_outputs([(log_path, "--out"), (js, "--out"), (png_path, "--out")],
                          overwrite=overwrite, inputs=inputs)
        except OutputError as exc:
            _fail(str(exc))
        base: dict[str, float] = {}
        if sizes != "reference" and trajectory in TRACK_SIZES[sizes]:
            base = dict(track_options(sizes, trajectory))
        mp0 = load_params_option(model, "--model")
        pp0 = None if plant == TWIN_OF_MODEL else load_params_option(plant, "--plant")
        try:
            scenario = Scenario(
                model=mp0, plant=pp0, controller=kind, trajectory=trajectory,
                trajectory_options=tuple({**base, **opts}.items()), load_kg=payload,
                tcas_per_side=tcas_per_side, wind_factor=wind,
                imu=ImuModel(noise_deg=imu_noise), lead_in_s=lead_in, duration_s=duration,
                seed=seed, method=method, start=Start(start))
            ref = scenario.reference()
        except ValueError as exc:
            _fail(f"--option: {exc}")
        body = ref.inner.duration if duration is None else duration
        try:
            check_run_length(scenario.run_duration_s, scenario.dt_s, kind=kind.family,
                             duration_option="--duration (with --lead-in)", dt_option="")
        except RunLengthError as exc:
            _fail(str(exc))
        if skip > 0 and skip >= body:
            _fail(f"--skip: {skip:g} s is not inside the run: the trajectory lasts {body:g} s "
                  f"after the {lead_in:g} s lead-in; give --skip below {body:g}")
        mp, pp = scenario.model_params(), scenario.plant_params()

        console = Console()
        reach = reachable(pp, {trajectory: ref.inner})
        for msg in reach.warnings():
            console.print(f"[bold yellow]warning[/]: plant '{pp.name}': {msg}")
        shown = ", ".join(f"{k}={v:g}" for k, v in scenario.trajectory_options) or "defaults"
        console.print(f"{trajectory} ({shown}) after a {lead_in:g} s lead-in (excluded from "
                      f"the metrics); controller {kind.value}, model '{mp.name}', plant "
                      f"'{pp.name}'")

        from tcawrist.cli.progress import progress_callback

        observers = []
        if live:
            from tcawrist.viz.live import LiveWindow, display_available

            if not display_available():
                _fail("--live: no display; replay the log afterwards with "
                      "tcawrist show --log LOG --replay --gif REPLAY.gif")
            observers.append(LiveWindow(t_max_C=pp.supply.max_temperature_C,
                                        title=f"tcawrist track {trajectory}, {kind.value}"))
        with progress_callback("closed loop") as cb:
            run = scenario.run(observers=observers, on_progress=cb)
        res, wall = run.result, run.wall_s
        x0 = res.x[0]
        res.meta.update({"method": method, "start": start,
                         "start_theta_deg": math.degrees(x0[0]),
                         "start_phi_deg": math.degrees(x0[1])})

        summary = res.summary()
        headline = run.metrics
        summary["metrics"] = headline.to_dict(degrees=True)  # after the lead-in
        summary["metrics_from_s"] = lead_in
        summary["metrics_whole_run"] = res.metrics_from(0.0).to_dict(degrees=True)
        summary.update({"model": mp.name, "plant": pp.name, "controller": kind.value,
                        "estimator": res.meta.get("estimator"), "lead_in_s": lead_in,
                        "trajectory": trajectory,
                        "trajectory_options": dict(scenario.trajectory_options)})
        summary["wall_time_s"] = wall
        summary["reachable"] = [e.message() for e in reach.entries]
        windows = [(f"after the {lead_in:g} s lead-in" if lead_in > 0 else "whole run",
                    headline)]
        if skip > 0:
            t0 = lead_in + skip
            extra = res.metrics_from(t0)
            summary[f"metrics_from_{t0:g}s"] = extra.to_dict(degrees=True)
            windows.append((f"t >= {t0:g} s", extra))
        from tcawrist.viz.plots import plot_top_view_result

        with Staged([log_path, js, png_path], overwrite=overwrite) as st:
            res.to_csv(st.path(log_path))
            st.path(js).write_text(json.dumps(summary, indent=2, default=str) + "\n")
            plot_top_view_result(
                res, st.path(png_path), boundary=reach.boundary,
                title=f"{trajectory}, {kind.value}: plant {pp.name}, model {mp.name}, "
                      f"load {1e3 * payload:g} g, wind x{wind:g}")
        for label, met in windows:
            d = met.to_dict(degrees=True)
            table = Table(title=f"tracking error ({label}), degrees")
            for col in ("", "RMSE (°)", "ME (°)", "MAE (°)"):
                table.add_column(col, justify="right")
            table.add_row("bending angle θ", f"{d['theta_rmse_deg']:.3f}",
                          f"{d['theta_me_deg']:.3f}", f"{d['theta_mae_deg']:.3f}")
            table.add_row("bending direction φ", f"{d['phi_rmse_deg']:.3f}",
                          f"{d['phi_me_deg']:.3f}", f"{d['phi_mae_deg']:.3f}")
            table.add_row("top view", f"{d['topview_rmse_deg']:.3f}",
                          f"{d['topview_me_deg']:.3f}", "")
            console.print(table)
        console.print(f"controller {kind.value} (estimator: {res.meta['estimator']}), model "
                      f"{mp.name}, plant {pp.name}")
        console.print(f"P in [{summary['min_power_W']:.2f}, {summary['max_power_W']:.2f}] W, "
                      f"T max {summary['max_temperature_C']:.1f} °C (guard estimate "
                      f"{summary['max_temperature_estimate_C']:.1f} °C), "
                      f"{len(res.events)} controller failure(s), wall time {wall:.1f} s")
        if res.events:
            console.print(f"[yellow]first failure[/]: t = {res.events[0].t:g} s: "
                          f"{res.events[0].message}")
        console.print(f"wrote {log_path}, {js} and {png_path}")
