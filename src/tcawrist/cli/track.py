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


def _load_params(name: str, option: str) -> Any:
    from tcawrist import params

    try:
        return params.load(name)
    except params.ParameterError as exc:
        _fail(f"{option}: {exc}")


def register(app: typer.Typer) -> None:
    """Add the ``track`` command to ``app``."""

    @app.command()
    def track(
        trajectory: Annotated[str, typer.Option(
            "--trajectory", help="circle, square, star, steps, sweep or bandwidth.")] = "circle",
        controller: Annotated[str, typer.Option(
            "--controller", help="pid-paper (alias pid), nmpc-paper (the paper's NMPC: "
            "open-loop temperature) or nmpc-ekf (alias nmpc).")] = "pid",
        duration: Annotated[float | None, typer.Option(
            "--duration", help="Simulated time in s (default: the trajectory's duration).")
        ] = None,
        load: Annotated[str, typer.Option(
            "--load", help="Payload on the end plate, e.g. 0g, 50g, 0.05kg. From 150 g on, "
            "two TCAs are mounted per side (as in the paper).")] = "0g",
        wind: Annotated[float, typer.Option(
            "--wind", help="Airflow factor on the plant's thermal conductivity (1 = still "
            "air); the controller's model is not told.")] = 1.0,
        plant: Annotated[str, typer.Option(
            "--plant", help="Plant parameters: preset or TOML file.")] = "twin",
        model: Annotated[str, typer.Option(
            "--model", help="Controller's model parameters: preset or TOML file.")] = "paper",
        out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("runs/track"),
        seed: Annotated[int, typer.Option("--seed", help="Seed of the IMU noise.")] = 0,
        imu_noise: Annotated[float, typer.Option(
            "--imu-noise", help="IMU white-noise std on each top-view component, deg.")] = 0.0,
        method: Annotated[str, typer.Option(
            "--method", help="Plant integrator: adaptive (CVODES) or rk4.")] = "adaptive",
        option: Annotated[list[str], typer.Option(
            "--option", "-o", help="Trajectory option key=value, e.g. radius_deg=4 or "
            "period_s=90; repeat for several.")] = [],  # noqa: B006
        skip: Annotated[float, typer.Option(
            "--skip", help="Also report metrics from this time on (s), after the start "
            "transient.")] = 0.0,
        start: Annotated[str, typer.Option(
            "--start", help="Initial plant state: settled (at rest at its own equilibrium "
            "with the TCAs at ambient, like a rig before a run) or straight.")] = "settled",
        tcas_per_side: Annotated[int | None, typer.Option(
            "--tcas-per-side", help="Override the TCA count per side (default: 1, or 2 from "
            "150 g of load).")] = None,
    ) -> None:
        """Track a reference in closed loop; write a CSV log, metrics JSON and top-view PNG."""
        import json

        from rich.console import Console
        from rich.table import Table

        if trajectory not in ("circle", "square", "star", "steps", "sweep", "bandwidth"):
            _fail(f"--trajectory: expected circle, square, star, steps, sweep or bandwidth, "
                  f"got {trajectory!r}")
        if method not in ("adaptive", "rk4"):
            _fail(f"--method: expected adaptive or rk4, got {method!r}")
        if start not in ("settled", "straight"):
            _fail(f"--start: expected settled or straight, got {start!r}")
        if not (math.isfinite(wind) and wind > 0):
            _fail(f"--wind: the airflow factor must be > 0, got {wind}")
        if not (math.isfinite(imu_noise) and imu_noise >= 0):
            _fail(f"--imu-noise: must be >= 0 deg, got {imu_noise}")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            _fail(f"--duration: must be > 0 s, got {duration}")
        if tcas_per_side is not None and not 1 <= tcas_per_side <= 8:
            _fail(f"--tcas-per-side: must be in 1..8, got {tcas_per_side}")
        try:
            payload = parse_load(load)
            opts = parse_options(option)
        except ValueError as exc:
            _fail(str(exc))

        from tcawrist.analysis.reach import reachable
        from tcawrist.experiments.scenario import ControllerKind, Scenario, Start
        from tcawrist.sim import ImuModel

        try:
            kind = ControllerKind.parse(controller)
        except ValueError as exc:
            _fail(f"--controller: {exc}")
        try:
            scenario = Scenario(
                model=_load_params(model, "--model"), plant=_load_params(plant, "--plant"),
                controller=kind, trajectory=trajectory,
                trajectory_options=tuple(opts.items()), load_kg=payload,
                tcas_per_side=tcas_per_side, wind_factor=wind,
                imu=ImuModel(noise_deg=imu_noise), lead_in_s=0.0, duration_s=duration,
                seed=seed, method=method, start=Start(start))
            ref = scenario.reference()
        except ValueError as exc:
            _fail(f"--option: {exc}")
        mp, pp = scenario.model_params(), scenario.plant_params()

        console = Console()
        reach = reachable(pp, {trajectory: ref.inner})
        for msg in reach.warnings():
            console.print(f"[bold yellow]warning[/]: plant '{pp.name}': {msg}")

        from tcawrist.cli.progress import progress_callback

        with progress_callback("closed loop") as cb:
            run = scenario.run(on_progress=cb)
        res, wall = run.result, run.wall_s
        x0 = res.x[0]
        res.meta.update({"method": method, "start": start,
                         "start_theta_deg": math.degrees(x0[0]),
                         "start_phi_deg": math.degrees(x0[1])})

        out.mkdir(parents=True, exist_ok=True)
        stem = f"track_{trajectory}_{controller}"
        log = res.to_csv(out / f"{stem}.csv")
        summary = res.summary()
        summary["wall_time_s"] = wall
        summary["reachable"] = [e.message() for e in reach.entries]
        if skip > 0:
            summary[f"metrics_from_{skip:g}s"] = res.metrics_from(skip).to_dict(degrees=True)
        js = out / f"{stem}_metrics.json"
        js.write_text(json.dumps(summary, indent=2, default=str) + "\n")
        from tcawrist.viz.plots import plot_top_view_result

        png = plot_top_view_result(
            res, out / f"{stem}_top_view.png", boundary=reach.boundary,
            title=f"{trajectory}, {kind.value}: plant {pp.name}, model {mp.name}, "
                  f"load {1e3 * payload:g} g, wind x{wind:g}")
        windows = [("whole run", res.metrics)]
        if skip > 0:
            windows.append((f"t >= {skip:g} s", res.metrics_from(skip)))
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
        console.print(f"wrote {log}, {js} and {png}")
