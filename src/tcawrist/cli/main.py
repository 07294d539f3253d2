"""The `tcawrist` command line. Heavy imports live inside the commands: `--help` is instant."""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    name="tcawrist",
    help="Simulate, identify and control TCA-driven robotic wrists. Angles at this interface "
    "are in degrees, powers in W, temperatures in °C, times in s.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
params_app = typer.Typer(help="Inspect parameter sets (presets or TOML files).",
                         no_args_is_help=True)
app.add_typer(params_app, name="params")


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _load_params(name: str):  # noqa: ANN202
    from tcawrist import params

    try:
        return params.load(name)
    except params.ParameterError as exc:
        _fail(str(exc))


@params_app.command("show")
def params_show(
    name: Annotated[str, typer.Argument(help="Preset name (paper, twin, ...) or TOML file.")],
    toml: Annotated[bool, typer.Option("--toml", help="Print as a TOML file instead.")] = False,
) -> None:
    """Print a parameter set with its units (file units and SI)."""
    from rich.console import Console
    from rich.table import Table

    from tcawrist import params

    p = _load_params(name)
    if toml:
        typer.echo(params.to_toml(p), nl=False)
        return
    table = Table(title=f"parameter set '{p.name}'", caption=p.description)
    for col in ("key (file unit)", "value", "SI field", "meaning"):
        table.add_column(col)
    for row in params.describe(p):
        table.add_row(*row)
    Console().print(table)
    typer.echo(f"derived: delta0 = {p.link_rest_angle_rad * 57.29577951308232:.2f} deg, "
               f"P_max = {p.max_power_W:.2f} W, C_th/lambda = {p.thermal_time_constant_s:.1f} s")


@params_app.command("list")
def params_list() -> None:
    """List the shipped presets."""
    from tcawrist import params

    for name in params.presets():
        typer.echo(name)


_QTY = re.compile(r"^\s*([-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)\s*([a-zA-Z%]*)\s*$")


def parse_quantity(text: str, unit: str, option: str) -> float:
    """Parse ``"3W"``, ``"120s"``, ``"2 min"`` style values into the base unit."""
    scales = {"W": {"W": 1.0, "mW": 1e-3, "": 1.0},
              "s": {"s": 1.0, "ms": 1e-3, "min": 60.0, "": 1.0},
              "Hz": {"Hz": 1.0, "mHz": 1e-3, "": 1.0}}[unit]
    m = _QTY.match(text)
    if not m or m.group(2) not in scales:
        _fail(f"{option}: cannot read {text!r} as a value in {unit} "
              f"(units: {', '.join(u for u in scales if u)})")
    return float(m.group(1)) * scales[m.group(2)]


@app.command()
def simulate(
    input: Annotated[str, typer.Option("--input", help="Input shape: sine, step or constant.")
                     ] = "sine",
    tca: Annotated[list[int], typer.Option("--tca", help="TCA(s) driven, 1-3; repeat the "
                                           "option for several (phases spread evenly).")] = [1],  # noqa: B006
    freq: Annotated[str, typer.Option("--freq", help="Sine frequency, e.g. 0.0167 or 1/60 Hz "
                                      "given as '0.0167Hz'.")] = "0.0167",
    amplitude: Annotated[str, typer.Option("--amplitude", help="Peak power per TCA, e.g. 3W. "
                                           "A sine runs from 0 to this peak.")] = "3W",
    duration: Annotated[str, typer.Option("--duration", help="Simulated time, e.g. 120s.")
                        ] = "120s",
    params: Annotated[str, typer.Option("--params", help="Preset or TOML file.")] = "paper",
    dt: Annotated[float, typer.Option("--dt", help="Control (sample) period in s.")] = 0.1,
    method: Annotated[str, typer.Option("--method", help="adaptive (CVODES) or rk4.")
                      ] = "adaptive",
    links: Annotated[str, typer.Option("--links", help="derived, or paper (printed relations)."
                                       )] = "derived",
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out"),
    fmt: Annotated[str, typer.Option("--format", help="Log format: csv or parquet.")] = "csv",
) -> None:
    """Run an open-loop experiment; write a log and a PNG plot of theta, phi, T and P."""
    import math

    from tcawrist.sim.inputs import OpenLoopInput

    if input not in ("sine", "step", "constant"):
        _fail(f"--input: expected sine, step or constant, got {input!r}")
    if fmt not in ("csv", "parquet"):
        _fail(f"--format: expected csv or parquet, got {fmt!r}")
    if method not in ("adaptive", "rk4"):
        _fail(f"--method: expected adaptive or rk4, got {method!r}")
    if links not in ("derived", "paper"):
        _fail(f"--links: expected derived or paper, got {links!r}")
    if any(i not in (1, 2, 3) for i in tca) or len(set(tca)) != len(tca):
        _fail(f"--tca: expected distinct TCA numbers among 1, 2, 3, got {tca}")
    if not dt > 0:
        _fail(f"--dt: must be > 0 s, got {dt}")
    f_hz = parse_quantity(freq, "Hz", "--freq")
    amp = parse_quantity(amplitude, "W", "--amplitude")
    dur = parse_quantity(duration, "s", "--duration")
    if dur <= 0 or not math.isfinite(dur):
        _fail(f"--duration: must be > 0 s, got {duration!r}")
    p = _load_params(params)
    if not 0 <= amp <= p.max_power_W:
        _fail(f"--amplitude: {amp:g} W is outside [0, P_max = {p.max_power_W:g} W] of '{p.name}'")
    if input == "sine" and not f_hz > 0:
        _fail(f"--freq: must be > 0 Hz for a sine, got {freq!r}")
    drive = OpenLoopInput(shape=input, tcas=tuple(tca), amplitude_W=amp, freq_Hz=f_hz)

    from tcawrist.model import WristModel
    from tcawrist.sim import simulate as run
    from tcawrist.viz.plots import plot_result

    model = WristModel(p, links=links, plate=links)
    from tcawrist.cli.progress import progress_callback

    with progress_callback("simulating", enabled=dur / dt > 500) as cb:
        res = run(model, drive, dur, dt=dt, method=method, on_progress=cb)
    out.mkdir(parents=True, exist_ok=True)
    log = res.save(out / f"simulate.{fmt}")
    fig = plot_result(res, out / "simulate.png", title=f"{p.name}: {drive.label()}",
                      max_temperature_C=p.supply.max_temperature_C)
    th = res.theta * 180 / math.pi
    typer.echo(f"theta max {th.max():.2f} deg, final {th[-1]:.2f} deg; "
               f"T max {res.temperatures.max():.1f} C")
    typer.echo(f"wrote {log} and {fig}")


def _register_optional() -> None:
    """Attach commands from modules that register themselves (show, track, rig, ...)."""
    for mod in ("tcawrist.cli.show", "tcawrist.cli.track", "tcawrist.cli.audit",
                "tcawrist.cli.identify", "tcawrist.cli.rig", "tcawrist.cli.reproduce",
                "tcawrist.cli.sweep"):
        try:
            module = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise
            continue
        module.register(app)


_register_optional()


def main() -> None:
    """Entry point."""
    app()
