"""``tcawrist arm``: the multi-segment arm — closed-loop tracking of the tip and 3-D drawings.

* ``tcawrist arm track --modules 3 --trajectory square --controller {pid-paper,pid-tuned,nmpc}
  [--arm FILE]``: the tip's path in the top view, PID per module or the whole-arm NMPC,
  against the arm's digital twin; writes the log (CSV), the metrics (JSON: tip RMSE / ME in
  mm, per-module errors) and the top-view figure of Fig. "demo2"(b, c).
* ``tcawrist arm show``: the arm at module poses (``--pose 10,0,10,0,10,0`` in degrees),
  or a GIF of a logged run (``--log run.csv --gif run.gif``).

Outputs are checked before any work and never replaced without ``--overwrite``; user errors
end with one line and exit code 2. Heavy imports live inside the commands.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

__all__ = ["register", "arm_params_for", "parse_pose"]

_CONTROLLERS = ("pid-paper", "pid-tuned", "nmpc", "nmpc-open-loop")


def _fail(msg: str) -> NoReturn:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def arm_params_for(modules: int, arm: str | None) -> Any:
    """The arm of ``--arm`` (a preset or file) or, without it, the default of ``--modules``.

    Without ``--arm``: :func:`tcawrist.experiments.arm.default_arm` (``arm3`` for three
    modules, else N ``mini`` modules hanging).

    Raises
    ------
    ValueError
        Bad count, unreadable arm, or a file whose module count differs from ``modules``.
    """
    from tcawrist.arm_params import ParameterError, load_arm
    from tcawrist.experiments.arm import default_arm

    if not 1 <= modules <= 12:
        raise ValueError(f"--modules: must be in 1..12, got {modules}")
    if arm is not None:
        try:
            a = load_arm(arm)
        except (ParameterError, OSError) as exc:
            raise ValueError(f"--arm: {exc}") from None
        if a.n_modules != modules:
            raise ValueError(f"--arm: {arm} has {a.n_modules} modules, --modules says "
                             f"{modules}")
        return a
    return default_arm(modules)


def parse_pose(text: str, n: int) -> Any:
    """``"10,0,12,90,..."`` (degrees, theta/phi per module) -> poses (N, 2) in rad.

    Two numbers are used for every module.
    """
    import numpy as np

    try:
        v = [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise ValueError(f"--pose: cannot read {text!r}; write theta,phi per module in "
                         f"degrees, e.g. 10,0,10,0,10,0") from None
    if len(v) == 2:
        v = v * n
    if len(v) != 2 * n or not all(math.isfinite(x) for x in v):
        raise ValueError(f"--pose: need 2 or {2 * n} finite numbers (theta,phi per module, "
                         f"degrees), got {len(v)}")
    p = np.radians(np.asarray(v).reshape(n, 2))
    if np.any(p[:, 0] < 0) or np.any(p[:, 0] > math.radians(90)):
        raise ValueError("--pose: every theta must be in [0, 90] degrees")
    return p


def _single_threaded_blas() -> None:
    """Small dense products (the NMPC's 70-variable QP) run fastest on one BLAS thread;
    several threads on a loaded machine make them 10-100 times slower. Set before numpy is
    first imported (a no-op afterwards)."""
    if "numpy" not in sys.modules:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")


def _read_arm_log(path: Path, n: int) -> tuple[Any, Any]:
    """Times (s) and module poses (n_rows, N, 2, rad) of an arm log (true, else measured)."""
    import csv

    import numpy as np

    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"--log: cannot read {path}: {exc}") from None
    if not rows:
        raise ValueError(f"--log: {path} has no rows")
    cols = rows[0].keys()
    for kind in ("", "meas_"):
        names = [(f"{kind}theta{m + 1}_deg", f"{kind}phi{m + 1}_deg") for m in range(n)]
        if n == 1:
            names = [(f"{kind}theta_deg", f"{kind}phi_deg")]
        if all(a in cols and b in cols for a, b in names):
            break
    else:
        raise ValueError(f"--log: {path} is not a log of a {n}-module arm (no theta{n}_deg / "
                         f"meas_theta{n}_deg columns); give --modules or --arm of that arm")
    try:
        t = np.array([float(r["t_s"]) for r in rows])
        poses = np.radians(np.array([[[float(r[a]), float(r[b])] for a, b in names]
                                     for r in rows]))
    except (KeyError, ValueError) as exc:
        raise ValueError(f"--log: {path}: bad value ({exc})") from None
    return t, poses


def register(app: typer.Typer) -> None:
    """Add the ``arm`` command group (``track``, ``show``) to ``app``."""
    arm_app = typer.Typer(help="The multi-segment arm (N wrist modules in series): track the "
                          "tip, draw the arm.", no_args_is_help=True)
    app.add_typer(arm_app, name="arm")

    @arm_app.command("track")
    def track(
        modules: Annotated[int, typer.Option(
            "--modules", help="Number of modules (3: the arm3 preset).")] = 3,
        trajectory: Annotated[str, typer.Option(
            "--trajectory", help="square (paper: 200 s), circle (paper: 180 s), "
            "square-fast, circle-fast (60 s) or circle-large (80 mm).")] = "square",
        controller: Annotated[str, typer.Option(
            "--controller", help="pid-paper (alias pid), pid-tuned, nmpc (whole-arm NMPC, "
            "temperature EKF) or nmpc-open-loop.")] = "nmpc",
        arm: Annotated[str | None, typer.Option(
            "--arm", help="Arm preset (arm3, arm3_upright) or TOML file; default: the "
            "arm of --modules.")] = None,
        lead_in: Annotated[float, typer.Option(
            "--lead-in", help="Hold the start point first (s); excluded from the metrics."
        )] = 20.0,
        cycles: Annotated[float, typer.Option("--cycles", help="Laps of the path.")] = 1.0,
        option: Annotated[list[str], typer.Option(
            "--option", "-o", help="Path option key=value: radius_mm, side_mm, period_s, "
            "rotation_rad, phase_rad.")] = [],  # noqa: B006
        plant: Annotated[str, typer.Option(
            "--plant", help="twin (the model's arm with per-module twin effects) or "
            "nominal (the model itself).")] = "twin",
        imu_noise: Annotated[float, typer.Option(
            "--imu-noise", help="IMU white noise on each top-view component, deg.")] = 0.0,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the IMU noise.")] = 0,
        out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("runs/arm"),
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace existing output files.")] = False,
        progress: Annotated[bool, typer.Option(
            "--progress/--no-progress", help="Show a progress bar.")] = True,
    ) -> None:
        """Track the tip's path in the top view; write log, metrics JSON and top-view PNG."""
        _single_threaded_blas()
        import json

        import numpy as np

        from tcawrist.cli.outputs import OutputError, Staged, check_folder, check_outputs
        from tcawrist.cli.track import parse_options

        try:
            from tcawrist.experiments.arm import ArmController

            kind = ArmController.parse(controller)
        except ValueError as exc:
            _fail(f"--controller: {exc}")
        from tcawrist.control.arm_references import ARM_TRAJECTORIES

        if trajectory not in ARM_TRAJECTORIES:
            _fail(f"--trajectory: expected one of {', '.join(ARM_TRAJECTORIES)}, got "
                  f"{trajectory!r}")
        if plant not in ("twin", "nominal"):
            _fail(f"--plant: expected twin or nominal, got {plant!r}")
        if not (math.isfinite(lead_in) and 0 <= lead_in <= 3600):
            _fail(f"--lead-in: must be in [0, 3600] s, got {lead_in}")
        if not (math.isfinite(cycles) and 0 < cycles <= 20):
            _fail(f"--cycles: must be in (0, 20], got {cycles}")
        if not (math.isfinite(imu_noise) and 0 <= imu_noise <= 90):
            _fail(f"--imu-noise: must be in [0, 90] deg, got {imu_noise}")
        if not 0 <= seed < 2 ** 63:
            _fail(f"--seed: must be in 0..2^63-1, got {seed}")
        try:
            opts = parse_options(option)
            a = arm_params_for(modules, arm)
        except ValueError as exc:
            _fail(str(exc))
        stem = f"arm_{trajectory}_{kind.value}"
        log_path, js, png = out / f"{stem}.csv", out / f"{stem}_metrics.json", \
            out / f"{stem}_top_view.png"
        inputs = [Path(arm)] if arm is not None and Path(arm).is_file() else []
        try:
            check_folder(out)
            check_outputs([(log_path, "--out"), (js, "--out"), (png, "--out")],
                          overwrite=overwrite, inputs=inputs)
        except OutputError as exc:
            _fail(str(exc))

        from rich.console import Console

        from tcawrist.experiments.arm import ArmScenario
        from tcawrist.sim.sensors import ImuModel

        try:
            sc = ArmScenario(model=a, plant=a if plant == "nominal" else None,
                             controller=kind, trajectory=trajectory,
                             trajectory_options=tuple(opts.items()), lead_in_s=lead_in,
                             cycles=cycles, imu=ImuModel(noise_deg=imu_noise), seed=seed)
            ref = sc.reference()
            ref.ik.solve(ref.path.xy(np.linspace(0, ref.path.duration, 400)))  # reach
        except ValueError as exc:
            _fail(f"--option: {exc}")
        if ref.duration / sc.dt_s > 200_000:
            _fail(f"the run is {ref.duration:g} s: more than 200000 periods; shorten "
                  f"--cycles or period_s")
        console = Console()
        console.print(f"arm {a.name} ({a.n_modules} modules, {a.mounting.value}, TCAs per "
                      f"side {'/'.join(map(str, a.counts))}); {trajectory} after a "
                      f"{lead_in:g} s lead-in; controller {kind.value}; plant "
                      f"{sc.plant_params().name}")
        from tcawrist.cli.progress import progress_callback

        with progress_callback("arm closed loop", enabled=progress) as cb:
            run = sc.run(on_progress=cb)
        res, m = run.result, run.metrics
        if not run.reach.ok:
            for msg in run.reach.messages:
                console.print(f"[bold yellow]warning[/]: {msg}")
        summary = res.summary()
        summary.pop("metrics", None)
        summary.update({"arm_metrics": m.to_dict(), "arm": a.name, "modules": a.n_modules,
                        "controller": kind.value, "trajectory": trajectory,
                        "trajectory_options": opts, "plant": sc.plant_params().name,
                        "lead_in_s": lead_in, "wall_time_s": run.wall_s,
                        "reach": run.reach.to_dict(),
                        "solve_time_median_ms": float(np.median(res.solve_time_s[:-1]) * 1e3),
                        "solve_time_p99_ms": float(
                            np.percentile(res.solve_time_s[:-1], 99) * 1e3)})
        from tcawrist.control.arm_metrics import tip_positions
        from tcawrist.model.arm import ArmModel
        from tcawrist.viz.arm_plots import plot_tip_top_view

        model = ArmModel(a)
        n = a.n_modules
        poses = res.x[:, :2 * n] if res.has_true_state else res.measurement
        tips = tip_positions(model, poses)[:, :2]
        ref_tips = tip_positions(model, res.reference)[:, :2]
        with Staged([log_path, js, png], overwrite=overwrite) as st:
            res.to_csv(st.path(log_path))
            st.path(js).write_text(json.dumps(summary, indent=2, default=str) + "\n")
            plot_tip_top_view(st.path(png), res.t, {kind.value: tips}, ref_tips,
                              title=f"{a.name}: {trajectory}, {kind.value}, plant "
                                    f"{sc.plant_params().name}", t_start=lead_in)
        mods = ", ".join(f"{math.degrees(x.theta_rmse):.2f}" for x in m.modules)
        console.print(f"tip (top view): RMSE {m.tip_rmse_mm:.2f} mm, ME {m.tip_me_mm:.2f} mm; "
                      f"θ RMSE per module {mods}°; T max {summary['max_temperature_C']:.1f} °C; "
                      f"{res.fallbacks} fallback(s); wall time {run.wall_s:.1f} s")
        console.print(f"wrote {log_path}, {js} and {png}")

    @arm_app.command("show")
    def show(
        modules: Annotated[int, typer.Option("--modules", help="Number of modules.")] = 3,
        arm: Annotated[str | None, typer.Option(
            "--arm", help="Arm preset or TOML file (default: the arm of --modules).")] = None,
        pose: Annotated[str, typer.Option(
            "--pose", help="theta,phi per module in degrees (two numbers: every module "
            "alike).")] = "10,0",
        out: Annotated[Path | None, typer.Option(
            "--out", help="Image of the pose (.png, .pdf, .svg; default arm.png).")] = None,
        log: Annotated[Path | None, typer.Option(
            "--log", help="Animate this logged arm run (.csv) instead.")] = None,
        gif: Annotated[Path | None, typer.Option(
            "--gif", help="With --log: the GIF (default: the log's name with .gif).")] = None,
        fps: Annotated[float, typer.Option("--fps", help="GIF frames per second.")] = 10.0,
        max_frames: Annotated[int, typer.Option(
            "--max-frames", help="Largest number of GIF frames.")] = 120,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace existing output files.")] = False,
    ) -> None:
        """Draw the arm at a pose (3-D), or animate a logged run to a GIF."""
        from tcawrist.cli.outputs import OutputError, Staged, check_outputs

        try:
            a = arm_params_for(modules, arm)
        except ValueError as exc:
            _fail(str(exc))
        if log is None:
            if gif is not None:
                _fail("--gif: needs --log (the run to animate)")
            target = out or Path("arm.png")
            if target.suffix.lower() not in (".png", ".pdf", ".svg"):
                _fail(f"--out: {target} must end in .png, .pdf or .svg")
            try:
                poses = parse_pose(pose, a.n_modules)
                check_outputs([(target, "--out")], overwrite=overwrite)
            except (ValueError, OutputError) as exc:
                _fail(str(exc))
            from tcawrist.model.arm import ArmModel
            from tcawrist.viz.arm3d import render_arm_pose

            with Staged([target], overwrite=overwrite) as st:
                render_arm_pose(ArmModel(a), poses, st.path(target))
            typer.echo(f"wrote {target}")
            return
        if out is not None:
            _fail("--out: draws one pose; with --log give --gif")
        target = gif or log.with_suffix(".gif")
        if target.suffix.lower() != ".gif":
            _fail(f"--gif: {target} must end in .gif")
        if not log.is_file():
            _fail(f"--log: {log} does not exist")
        if not (math.isfinite(fps) and 0 < fps <= 60):
            _fail(f"--fps: must be in (0, 60], got {fps}")
        if not 1 <= max_frames <= 2000:
            _fail(f"--max-frames: must be in 1..2000, got {max_frames}")
        try:
            check_outputs([(target, "--gif")], overwrite=overwrite, inputs=[log])
            t, poses = _read_arm_log(log, a.n_modules)
        except (ValueError, OutputError) as exc:
            _fail(str(exc))
        from tcawrist.model.arm import ArmModel
        from tcawrist.viz.arm3d import animate_arm

        with Staged([target], overwrite=overwrite) as st:
            animate_arm(ArmModel(a), t, poses, st.path(target), fps=fps, max_frames=max_frames)
        typer.echo(f"wrote {target}")
