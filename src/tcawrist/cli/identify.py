"""`tcawrist identify`: fit TCA and wrist parameters to an open-loop log.

``--fit fan_gain[,fan_exponent]`` fits the ``[fan]`` section instead, to a log of fan
steps (:func:`tcawrist.ident.fans.identify_fans`): from measured temperatures where the log
has them, else from the pose through the model's static map.

Heavy imports live inside the command so that ``tcawrist --help`` stays instant.

Outputs follow one rule: every output path is checked before the fit (not the input, not
an existing file unless ``--overwrite``, a writable folder), and the three files (the
fitted TOML, the JSON report, the PNG) are written under temporary names and renamed into
place only when all three are complete, so an error leaves none of them behind.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from tcawrist.ident.fit import IdentResult
    from tcawrist.params import WristParams

__all__ = ["register", "identify_command", "check_outputs", "write_outputs", "print_result",
           "OutputError"]


class OutputError(ValueError):
    """An output path cannot be written; the message names it and the fix."""


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _fmt(values: tuple[float, ...]) -> str:
    if len(set(values)) == 1:
        return f"{values[0]:.5g}"
    return "[" + ", ".join(f"{v:.5g}" for v in values) + "]"


def _writable_dir(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (or in the folders it would create)."""
    probe_dir = folder
    while not probe_dir.exists():
        if probe_dir.parent == probe_dir:
            return False
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        return False
    probe = probe_dir / f".tcawrist-probe-{os.getpid()}"
    try:
        probe.touch(exist_ok=False)
    except OSError:
        return False
    probe.unlink(missing_ok=True)
    return True


def check_outputs(outputs: Sequence[tuple[str, Path, str]], inputs: Sequence[Path],
                  overwrite: bool) -> None:
    """Check output paths before any work.

    Parameters
    ----------
    outputs
        ``(option name, path, required suffix)`` of every file the command will write.
    inputs
        Files the command reads (never written).
    overwrite
        Whether existing outputs may be replaced.

    Raises
    ------
    OutputError
        An output that is an input, a folder, a duplicate, has the wrong suffix, exists
        (without ``overwrite``) or lies in a folder that cannot be written.
    """
    seen: dict[Path, str] = {}
    ins = {p.resolve(): p for p in inputs}
    for opt, path, suffix in outputs:
        res = path.resolve()
        if res in ins:
            raise OutputError(f"{opt}: {path} is the input log; an input is never "
                              f"overwritten: choose another {opt}")
        if res in seen:
            raise OutputError(f"{opt}: {path} is also the {seen[res]} file; give each output "
                              f"its own path")
        seen[res] = opt
        if path.suffix != suffix:
            raise OutputError(f"{opt}: the file must end in {suffix}, got {path}")
        if path.is_dir():
            raise OutputError(f"{opt}: {path} is a folder; give a file name ending in {suffix}")
        if path.exists() and not overwrite:
            raise OutputError(f"{opt}: {path} exists; pass --overwrite to replace it, or "
                              f"choose another path")
        if not _writable_dir(path.parent):
            raise OutputError(f"{opt}: cannot write into {path.parent} (not a writable "
                              f"folder); choose another path")


def write_outputs(res: IdentResult, log_name: str, start: WristParams, out: Path,
                  report: Path, plot: Path, extra: dict[str, Any] | None = None) -> None:
    """Write the fitted TOML, the JSON report and the validation PNG, all or none.

    Each is written under a temporary name, the TOML is read back, and only then are the
    three renamed into place; on any error the temporary files are removed.
    """
    import json

    from tcawrist import params as pmod
    from tcawrist.ident.validation import plot_validation

    fitted = res.params.replace(
        name=out.stem,
        description=f"identified from {log_name} starting from '{start.name}' "
                    f"(fitted: {', '.join(res.names)})")
    doc: dict[str, Any] = res.to_dict()
    doc["output"] = str(out)
    doc.update(extra or {})
    tmps = [p.with_name(f".{p.name}.part{p.suffix}") for p in (out, report, plot)]
    try:
        for p in (out, report, plot):
            p.parent.mkdir(parents=True, exist_ok=True)
        tmps[0].write_text(pmod.to_toml(fitted), encoding="utf-8")
        pmod.load(tmps[0])  # the file must read back
        tmps[1].write_text(json.dumps(doc, indent=2, allow_nan=True), encoding="utf-8")
        plot_validation(res.validation, tmps[2],
                        title=f"{log_name}: fitted {', '.join(res.names)}")
        for tmp, final in zip(tmps, (out, report, plot), strict=True):
            tmp.replace(final)
    finally:
        for tmp in tmps:
            tmp.unlink(missing_ok=True)


def print_result(res: IdentResult, log_name: str) -> None:
    """The fit's table, what was measured, identifiability, validation and warnings."""
    import math

    from rich.console import Console
    from rich.table import Table

    from tcawrist.ident.fit import CANDIDATES

    con = Console()
    table = Table(title=f"identified from {log_name} ({res.data.n_train} of {res.data.n} "
                        f"samples fitted, dt = {res.data.dt:g} s)")
    for col in ("parameter", "unit", "start", "fitted", "95 % CI (Gauss-Newton)",
                "model-error interval", "rel. std"):
        table.add_column(col)
    for e in res.estimates:
        ci = f"{_fmt(e.ci_low)} .. {_fmt(e.ci_high)}"
        me = f"{_fmt(e.me_low)} .. {_fmt(e.me_high)}" if e.me_low else "-"
        table.add_row(e.name, e.unit, _fmt(e.start), _fmt(e.value), ci, me,
                      f"{100 * e.relative_std:.2g} %")
    con.print(table)
    typer.echo(f"pose: {res.pose_source}; temperatures: {res.temperatures}"
               + (f" ({res.temperatures_note})" if res.temperatures_note else ""))
    if res.preprocessing is not None:
        for note in res.preprocessing.notes:
            typer.echo(note)
    typer.echo(f"held at start values (of {', '.join(CANDIDATES)}): "
               f"{', '.join(res.held) or 'none'}; all other constants too")
    temps = [i + 1 for i, u in enumerate(res.temperatures_used) if u]
    typer.echo(f"temperatures fitted: {', '.join(f'T{i}' for i in temps) or 'none (pose only)'}"
               f"; noise estimated: pose {res.noise['pose_deg']:.3g} deg"
               + (f", T {res.noise['temperature_C']:.3g} C" if "temperature_C" in res.noise
                  else ""))
    if res.bootstrap is not None:
        ratios = ", ".join(f"{e.name} {e.boot_std / e.theta_std:.2g}x"
                           for e in res.estimates if e.theta_std > 0)
        typer.echo(f"segment bootstrap ({res.bootstrap.segments} segments of "
                   f"{res.bootstrap.segment_s:.0f} s): std vs Gauss-Newton {ratios}")
    for line in res.identifiability.summary():
        typer.echo(line)
    v = res.validation
    typer.echo(f"held-out pose RMSE: start {v.rmse_start_deg:.4g} deg, fitted "
               f"{v.rmse_fitted_deg:.4g} deg"
               + ("" if v.rmse_temp_start_C is None or math.isnan(v.rmse_temp_start_C) else
                  f"; temperature RMSE: start {v.rmse_temp_start_C:.3g} C, fitted "
                  f"{v.rmse_temp_fitted_C:.3g} C"))
    for w in res.warnings:
        typer.secho(f"warning: {w}", fg=typer.colors.YELLOW, err=True)


def identify_command(
    log: Annotated[Path, typer.Argument(help="Open-loop log (.csv or .parquet) in the "
                                        "project's log schema (simulation or rig).")],
    params: Annotated[str, typer.Option("--params", help="Start parameters: preset or TOML "
                                        "file. Everything not fitted is held at these.")
                      ] = "paper",
    out: Annotated[Path, typer.Option("--out", help="Fitted parameter file (.toml).")
                   ] = Path("fitted.toml"),
    fit: Annotated[str | None, typer.Option(
        "--fit", help="Parameters to fit, comma-separated: k, b, c, C_th, lam (common to the "
        "three TCAs) or per TCA k1, c2, C_th3, lam1 ...; M (plate mass); friction, kappa "
        "(twin effects). Default: c,C_th from the pose alone, c,C_th,lam when the log has "
        "measured temperatures. fan_gain (and fan_exponent): the \\[fan] section's gain from "
        "a log of fan steps, on its own (docs/identification.md).")] = None,
    fix: Annotated[str, typer.Option("--fix", help="Parameters to hold at the start value "
                                     "(removed from the fitted set), e.g. k,b.")] = "",
    pose: Annotated[str, typer.Option(
        "--pose", help="Pose to fit: auto (the measured meas_* columns where the log has "
        "them, else theta_deg/phi_deg), measured, or true (a simulation's true state, with "
        "its temperatures: an oracle fit).")] = "auto",
    holdout: Annotated[float, typer.Option("--holdout", help="Fraction of the log, at its "
                                           "end, held out for validation.")] = 0.3,
    report: Annotated[Path | None, typer.Option("--report", help="JSON report (default: next "
                                                "to --out, .json).")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="Validation plot (default: next "
                                              "to --out, .png).")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing output "
                                            "files (never the input log).")] = False,
    pose_noise: Annotated[float, typer.Option("--pose-noise-deg", help="Initial guess of the "
                                              "pose noise (deg), re-estimated by the fit.")
                          ] = 0.05,
    temp_noise: Annotated[float, typer.Option("--temp-noise-C", help="Initial guess of the "
                                              "temperature noise (°C), re-estimated.")] = 0.5,
    steps: Annotated[int, typer.Option("--steps-per-sample", help="Radau IIA steps per "
                                       "sample period.")] = 1,
    max_samples: Annotated[int, typer.Option(
        "--max-samples", help="Memory bound: longer logs are decimated (never coarser than "
        "tau/20), then truncated, to this many samples (about 50 kB per fitted sample).")
    ] = 20_000,
    max_gap: Annotated[float, typer.Option(
        "--max-gap", help="Longest gap in the log (sample periods) that resampling "
        "bridges.")] = 4.0,
    max_iter: Annotated[int, typer.Option("--max-iter", help="Gauss-Newton iteration "
                                          "limit.")] = 50,
    consider: Annotated[str | None, typer.Option(
        "--consider", help="Held structural constants and their error ranges for the "
        "model-error interval, e.g. link_mass=-1:1,M=-0.2:0.2,friction=0:0.002,kappa=0:0.002 "
        "(relative for link_mass and M, absolute N m and 1/K otherwise); 'none' for none. "
        "Default: link_mass=-1:1,M=-0.2:0.2,friction=0:0.002.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress",
                                           help="Show progress bars.")] = True,
) -> None:
    """Identify parameters from an open-loop log (simulation-error fit, intervals, validation).

    Writes the fitted TOML (readable by `tcawrist params show`, `track --model`, `rig run
    --model`), a JSON report with estimates, Gauss-Newton and model-error intervals,
    correlations and the identifiability analysis, and a PNG of the held-out prediction.
    """
    from tcawrist import params as pmod
    from tcawrist.cli.progress import progress_callback
    from tcawrist.ident import FitOptions, IdentificationError, identify
    from tcawrist.ident.logs import PoseSource, read_ident_log
    from tcawrist.ident.uncertainty import parse_consider
    from tcawrist.sim.integrators import IntegrationError
    from tcawrist.sim.result import LogError

    report = report or out.with_suffix(".json")
    plot = plot or out.with_suffix(".png")
    try:
        check_outputs([("--out", out, ".toml"), ("--report", report, ".json"),
                       ("--plot", plot, ".png")], [log], overwrite)
    except OutputError as exc:
        _fail(str(exc))
    names = [n.strip() for n in (fit or "").split(",") if n.strip()]
    if any(n.startswith("fan_") for n in names):
        identify_fans_command(log, params, names, pose, out, report, plot, overwrite)
        return
    try:
        pose_src = PoseSource.parse(pose)
        cons = None if consider is None else parse_consider(consider)
        if max_iter < 1:
            raise ValueError(f"--max-iter: must be >= 1, got {max_iter}")
        opts = FitOptions(holdout=holdout, steps_per_sample=steps, pose_noise_deg=pose_noise,
                          temp_noise_C=temp_noise, max_samples=max_samples,
                          max_gap_periods=max_gap, max_iter=max_iter, consider=cons)
    except ValueError as exc:
        _fail(str(exc))
    try:
        start = pmod.load(params)
    except pmod.ParameterError as exc:
        _fail(str(exc))
    try:
        with progress_callback(f"reading {log.name}", unit="bytes", enabled=progress) as cb:
            data = read_ident_log(log, pose=pose_src, on_progress=cb)
    except LogError as exc:
        _fail(str(exc))
    try:
        with progress_callback("fitting", unit="Gauss-Newton iterations (limit)",
                               enabled=progress) as cb:
            res = identify(data, start, fit=fit, fix=fix, options=opts, on_progress=cb)
    except IdentificationError as exc:
        _fail(str(exc))
    except (FloatingPointError, IntegrationError) as exc:
        _fail(f"{log}: {exc}")
    try:
        write_outputs(res, log.name, start, out, report, plot)
    except OSError as exc:
        _fail(f"could not write the outputs ({exc}); nothing was written")
    print_result(res, log.name)
    typer.echo(f"{res.solution.iterations} Gauss-Newton iterations, {res.runtime_s:.1f} s; "
               f"wrote {out}, {report}, {plot}")


def identify_fans_command(log: Path, params: str, names: Sequence[str], pose: str, out: Path,
                          report: Path, plot: Path, overwrite: bool) -> None:
    """``tcawrist identify LOG --fit fan_gain[,fan_exponent]``: the fan fit of a fan-step log.

    The outputs were checked by the caller. Everything but the fan is held at ``--params``
    (identify the still-air constants first); the fitted TOML is that set with its
    ``[fan]`` section's fitted values.
    """
    import json

    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from tcawrist import params as pmod
    from tcawrist.cli.outputs import Staged
    from tcawrist.ident.fans import FAN_PARAMETERS, FanFitError, identify_fans, read_fan_log
    from tcawrist.ident.logs import PoseSource
    from tcawrist.sim.result import LogError
    from tcawrist.viz.report_figures import fig_fan_fit

    other = [n for n in names if n not in FAN_PARAMETERS]
    if other:
        _fail(f"--fit: {', '.join(other)} with the fan: the fan is fitted on its own, after "
              f"the still-air constants; fit {', '.join(other)} first from a log without fan "
              f"steps, then --fit fan_gain with --params FITTED.toml")
    try:
        pose_src = PoseSource.parse(pose)
        start = pmod.load(params)
    except ValueError as exc:  # ParameterError is one
        _fail(str(exc))
    try:
        data = read_fan_log(log, pose_src)
    except LogError as exc:
        _fail(str(exc))
    typer.echo(f"fitting {', '.join(names)} of {log.name} ({data.t.size} samples) ...")
    try:
        res = identify_fans(data, start, names)
    except FanFitError as exc:
        _fail(f"{log}: {exc}")
    fitted = res.params.replace(
        name=out.stem, description=f"identified from {log.name} starting from '{start.name}' "
                                   f"(fitted: {', '.join(res.names)}, {res.method})")
    doc = {"log": str(log), "start": start.name, "output": str(out),
           "pose_source": data.meta.get("pose_source"),
           "temperatures": data.meta.get("temperatures"), **res.to_dict()}
    if res.method == "temperatures":
        labels, unit, scale = ["T1", "T2", "T3"], "°C", 1.0
    else:
        labels, unit, scale = ["θ cos φ", "θ sin φ"], "°", math.degrees(1.0)
    with Staged([out, report, plot], overwrite=overwrite) as st:
        st.path(out).write_text(pmod.to_toml(fitted), encoding="utf-8")
        pmod.load(st.path(out))  # the file must read back
        st.path(report).write_text(json.dumps(doc, indent=2, allow_nan=True) + "\n",
                                   encoding="utf-8")
        fig_fan_fit(res.t, scale * res.measured, scale * res.predicted_start,
                    scale * res.predicted_fitted, labels, unit, data.duties, st.path(plot),
                    f"{log.name}: fitted {', '.join(res.names)} from the {res.method}")
    f = res.fit
    table = Table(title=f"fan identified from {log.name} ({f.n_samples} samples, from the "
                        f"{res.method})")
    for col in ("parameter", "start", "fitted", f"{100 * f.level:g} % interval"):
        table.add_column(col)
    table.add_row("fan_gain (g_max)", f"{start.fan.max_gain:.5g}", f"{f.max_gain:.5g}",
                  f"{f.max_gain_interval[0]:.5g} .. {f.max_gain_interval[1]:.5g}")
    if f.exponent_interval is not None:
        table.add_row("fan_exponent (m)", f"{start.fan.exponent:.5g}", f"{f.exponent:.5g}",
                      f"{f.exponent_interval[0]:.5g} .. {f.exponent_interval[1]:.5g}")
    Console().print(table)
    err_unit = "K" if res.method == "temperatures" else "deg"
    conv = 1.0 if res.method == "temperatures" else scale
    typer.echo(f"RMS error: start {conv * res.rmse_start:.4g} {err_unit}, fitted "
               f"{conv * res.rmse_fitted:.4g} {err_unit}"
               + (f"; heat-force scale {f.heat_scale:.4f}, IMU offset "
                  f"{np.degrees(f.offset_rad)[0]:.3f}, {np.degrees(f.offset_rad)[1]:.3f} deg"
                  if res.method == "pose" else ""))
    typer.echo(f"held at '{start.name}': everything but the fan's "
               f"{'gain and exponent' if f.exponent_interval is not None else 'gain'}")
    for w in res.warnings:
        typer.secho(f"warning: {w}", fg=typer.colors.YELLOW, err=True)
    typer.echo(f"wrote {out}, {report}, {plot}")


def register(app: typer.Typer) -> None:
    """Add the ``identify`` command to the `tcawrist` app."""
    app.command("identify")(identify_command)
