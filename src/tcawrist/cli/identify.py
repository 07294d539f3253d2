"""`tcawrist identify`: fit TCA and wrist parameters to an open-loop log.

Heavy imports live inside the command so that ``tcawrist --help`` stays instant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register", "identify_command"]


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _fmt(values: tuple[float, ...]) -> str:
    if len(set(values)) == 1:
        return f"{values[0]:.5g}"
    return "[" + ", ".join(f"{v:.5g}" for v in values) + "]"


def identify_command(
    log: Annotated[Path, typer.Argument(help="Open-loop log (.csv or .parquet) in the "
                                        "format of `tcawrist simulate`.")],
    params: Annotated[str, typer.Option("--params", help="Start parameters: preset or TOML "
                                        "file. Everything not fitted is held at these.")
                      ] = "paper",
    out: Annotated[Path, typer.Option("--out", help="Fitted parameter file (.toml).")
                   ] = Path("fitted.toml"),
    fit: Annotated[str | None, typer.Option(
        "--fit", help="Parameters to fit, comma-separated: k, b, c, C_th, lam (common to the "
        "three TCAs) or per TCA k1, c2, C_th3, lam1 ...; M (plate mass); friction, kappa "
        "(twin effects). Default: c,C_th from the pose alone, c,C_th,lam when the log has "
        "temperatures.")] = None,
    fix: Annotated[str, typer.Option("--fix", help="Parameters to hold at the start value "
                                     "(removed from the fitted set), e.g. k,b.")] = "",
    holdout: Annotated[float, typer.Option("--holdout", help="Fraction of the log, at its "
                                           "end, held out for validation.")] = 0.3,
    report: Annotated[Path | None, typer.Option("--report", help="JSON report (default: next "
                                                "to --out, .json).")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="Validation plot (default: next "
                                              "to --out, .png).")] = None,
    pose_noise: Annotated[float, typer.Option("--pose-noise-deg", help="Initial guess of the "
                                              "pose noise (deg), re-estimated by the fit.")
                          ] = 0.05,
    temp_noise: Annotated[float, typer.Option("--temp-noise-C", help="Initial guess of the "
                                              "temperature noise (°C), re-estimated.")] = 0.5,
    steps: Annotated[int, typer.Option("--steps-per-sample", help="Radau IIA steps per "
                                       "sample period.")] = 1,
) -> None:
    """Identify parameters from an open-loop log (simulation-error fit, 95 % CIs, validation).

    Writes the fitted TOML (readable by `tcawrist params show`), a JSON report with estimates,
    confidence intervals, correlations and the identifiability analysis, and a PNG of the
    held-out prediction.
    """
    import json
    import math

    from tcawrist import params as pmod
    from tcawrist.ident import FitOptions, IdentificationError, identify
    from tcawrist.ident.validation import plot_validation
    from tcawrist.sim.result import LogError, read_log

    if out.suffix != ".toml":
        _fail(f"--out: the fitted parameter file must end in .toml, got {out}")
    try:
        opts = FitOptions(holdout=holdout, steps_per_sample=steps, pose_noise_deg=pose_noise,
                          temp_noise_C=temp_noise)
    except ValueError as exc:
        _fail(str(exc))
    try:
        start = pmod.load(params)
    except pmod.ParameterError as exc:
        _fail(str(exc))
    try:
        data = read_log(log)
    except LogError as exc:
        _fail(str(exc))
    try:
        res = identify(data, start, fit=fit, fix=fix, options=opts)
    except IdentificationError as exc:
        _fail(str(exc))
    except FloatingPointError as exc:
        _fail(f"{log}: {exc}")

    fitted = res.params.replace(
        name=out.stem,
        description=f"identified from {log.name} starting from '{start.name}' "
                    f"(fitted: {', '.join(res.names)})")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(pmod.to_toml(fitted), encoding="utf-8")
    pmod.load(out)  # the file must read back
    report = report or out.with_suffix(".json")
    plot = plot or out.with_suffix(".png")
    doc: dict[str, Any] = res.to_dict()
    doc["output"] = str(out)
    report.write_text(json.dumps(doc, indent=2, allow_nan=True), encoding="utf-8")
    plot_validation(res.validation, plot, title=f"{log.name}: fitted {', '.join(res.names)}")

    from rich.console import Console
    from rich.table import Table

    con = Console()
    table = Table(title=f"identified from {log.name} ({res.data.n_train} of {res.data.n} "
                        f"samples fitted, dt = {res.data.dt:g} s)")
    for col in ("parameter", "unit", "start", "fitted", "95 % CI", "rel. std"):
        table.add_column(col)
    for e in res.estimates:
        ci = (f"{_fmt(e.ci_low)} .. {_fmt(e.ci_high)}")
        table.add_row(e.name, e.unit, _fmt(e.start), _fmt(e.value), ci,
                      f"{100 * e.relative_std:.2g} %")
    con.print(table)
    from tcawrist.ident.fit import CANDIDATES

    typer.echo(f"held at start values (of {', '.join(CANDIDATES)}): "
               f"{', '.join(res.held) or 'none'}; all other constants too")
    temps = [i + 1 for i, u in enumerate(res.temperatures_used) if u]
    typer.echo(f"temperatures fitted: {', '.join(f'T{i}' for i in temps) or 'none (pose only)'}"
               f"; noise estimated: pose {res.noise['pose_deg']:.3g} deg"
               + (f", T {res.noise['temperature_C']:.3g} C" if "temperature_C" in res.noise
                  else ""))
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
    typer.echo(f"{res.solution.iterations} Gauss-Newton iterations, {res.runtime_s:.1f} s; "
               f"wrote {out}, {report}, {plot}")


def register(app: typer.Typer) -> None:
    """Add the ``identify`` command to the `tcawrist` app."""
    app.command("identify")(identify_command)
