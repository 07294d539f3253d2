"""The `tcawrist` command line. Heavy imports live inside the commands: `--help` is instant.

Every command runs inside one error boundary (:mod:`tcawrist.cli.boundary`): a mistake ends
with exit code 2 and one line ``error: ...``; ``--debug`` shows the traceback instead. Every
command checks its outputs before it computes and never replaces an existing result
without ``--overwrite`` (:mod:`tcawrist.cli.outputs`).
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Annotated

import typer

from tcawrist.cli.boundary import ErrorBoundary

app = typer.Typer(
    name="tcawrist",
    help="Simulate, identify and control TCA-driven robotic wrists. Angles at this interface "
    "are in degrees, powers in W, temperatures in °C, times in s. No command replaces an "
    "existing output without --overwrite.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=ErrorBoundary,
)
params_app = typer.Typer(help="Inspect parameter sets (presets or TOML files).",
                         no_args_is_help=True)
app.add_typer(params_app, name="params")


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option(
        "--debug", help="Show the traceback of an error instead of its one-line message "
        "(also TCAWRIST_DEBUG=1; accepted anywhere on the line).")] = False,
) -> None:
    """Simulate, identify and control TCA-driven robotic wrists."""


OVERWRITE_HELP = "Replace existing output files (never the command's inputs)."


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _load_params(name: str):  # noqa: ANN202
    from tcawrist import params

    try:
        return params.load(name)
    except params.ParameterError as exc:
        _fail(str(exc))


def _input_files(*names: str | Path | None) -> list[Path]:
    """The arguments that name existing files (inputs an output must never replace)."""
    return [Path(n) for n in names if n is not None and Path(n).is_file()]


def _check(fn, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
    """Run a check of :mod:`tcawrist.cli.outputs` / :mod:`tcawrist.cli.limits`; fail on error."""
    from tcawrist.cli.limits import RunLengthError
    from tcawrist.cli.outputs import OutputError

    try:
        return fn(*args, **kwargs)
    except (OutputError, RunLengthError) as exc:
        _fail(str(exc))


@params_app.command("show")
def params_show(
    name: Annotated[str, typer.Argument(help="Preset name (paper, twin, ...) or TOML file.")],
    toml: Annotated[bool, typer.Option("--toml", help="Print as a TOML file instead.")] = False,
    out: Annotated[Path | None, typer.Option(
        "--out", help="Write the set as a TOML file here (a copy to edit); its name becomes "
        "the file's name.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help=OVERWRITE_HELP)] = False,
) -> None:
    """Print a parameter set with its units (file units and SI), or copy it to a TOML file."""
    from rich.console import Console
    from rich.table import Table

    from tcawrist import params

    if out is not None:
        from tcawrist.cli.outputs import Staged, check_outputs

        if out.suffix != ".toml":
            _fail(f"--out: parameter files end in .toml, got {out}")
        _check(check_outputs, [(out, "--out")], overwrite=overwrite,
               inputs=_input_files(name))
    p = _load_params(name)
    if out is not None:
        copy = p.replace(name=out.stem, description=(
            p.description if p.name == out.stem else
            f"copy of '{p.name}'" + (f": {p.description}" if p.description else "")))
        with Staged([out], overwrite=overwrite) as st:
            st.path(out).write_text(params.to_toml(copy), encoding="utf-8")
        typer.echo(f"wrote {out} (parameter set '{copy.name}', a copy of '{p.name}')")
        return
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


#: Why ``--links paper`` is refused (docs/model.md, "The literal published variant").
LINKS_PAPER_REFUSED = (
    "--links paper: the printed link relations make the mass matrix singular near the "
    "straight pose (M_phiphi grows without bound as theta -> 0 at phi -> 90 deg; "
    "tests/model/test_dynamics.py), so no open-loop run from the straight pose can be "
    "integrated (both rk4 and CVODES fail within seconds); use --links derived (the "
    "default, the well-posed derivation), or WristModel(p, links='paper', plate='paper') "
    "in Python to inspect the printed mass matrix")


@app.command()
def simulate(
    input: Annotated[str, typer.Option("--input", help="Input shape: sine, step or constant.")
                     ] = "sine",
    tca: Annotated[list[int], typer.Option("--tca", help="TCA(s) driven, 1-3; repeat the "
                                           "option for several (phases spread evenly).")] = [1],  # noqa: B006
    freq: Annotated[str, typer.Option("--freq", help="Sine frequency, e.g. 0.0167 or 1/60 Hz "
                                      "given as '0.0167Hz'; below the Nyquist limit "
                                      "1/(2 dt).")] = "0.0167",
    amplitude: Annotated[str, typer.Option("--amplitude", help="Peak power per TCA, e.g. 3W. "
                                           "A sine runs from 0 to this peak.")] = "3W",
    duration: Annotated[str, typer.Option("--duration", help="Simulated time, e.g. 120s "
                                          "(at most 10^6 periods).")] = "120s",
    params: Annotated[str, typer.Option("--params", help="Preset or TOML file.")] = "paper",
    dt: Annotated[float, typer.Option("--dt", help="Control (sample) period in s, "
                                      "0.0001-10.")] = 0.1,
    method: Annotated[str, typer.Option("--method", help="adaptive (CVODES) or rk4.")
                      ] = "adaptive",
    links: Annotated[str, typer.Option("--links", help="derived (the only variant that "
                                       "integrates; 'paper' is refused with the reason, "
                                       "see docs/model.md).")] = "derived",
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out"),
    fmt: Annotated[str, typer.Option("--format", help="Log format: csv or parquet.")] = "csv",
    overwrite: Annotated[bool, typer.Option("--overwrite", help=OVERWRITE_HELP)] = False,
) -> None:
    """Run an open-loop experiment; write a log and a PNG plot of theta, phi, T and P."""
    import math

    from tcawrist.cli.limits import check_run_length, nyquist_check
    from tcawrist.cli.outputs import Staged, check_folder, check_outputs
    from tcawrist.sim.inputs import OpenLoopInput

    if input not in ("sine", "step", "constant"):
        _fail(f"--input: expected sine, step or constant, got {input!r}")
    if fmt not in ("csv", "parquet"):
        _fail(f"--format: expected csv or parquet, got {fmt!r}")
    if method not in ("adaptive", "rk4"):
        _fail(f"--method: expected adaptive or rk4, got {method!r}")
    if links not in ("derived", "paper"):
        _fail(f"--links: expected derived or paper, got {links!r}")
    if links == "paper":
        _fail(LINKS_PAPER_REFUSED)
    if any(i not in (1, 2, 3) for i in tca) or len(set(tca)) != len(tca):
        _fail(f"--tca: expected distinct TCA numbers among 1, 2, 3, got {tca}")
    f_hz = parse_quantity(freq, "Hz", "--freq")
    amp = parse_quantity(amplitude, "W", "--amplitude")
    dur = parse_quantity(duration, "s", "--duration")
    if not (math.isfinite(dur) and dur > 0):
        _fail(f"--duration: must be > 0 s, got {duration!r}")
    _check(check_run_length, dur, dt, kind="open loop")
    if input == "sine":
        if not (math.isfinite(f_hz) and f_hz > 0):
            _fail(f"--freq: must be > 0 Hz for a sine, got {freq!r}")
        note = _check(nyquist_check, f_hz, dt)
        if note:
            typer.secho(f"warning: {note}", fg=typer.colors.YELLOW, err=True)
    log_path, png_path = out / f"simulate.{fmt}", out / "simulate.png"
    _check(check_folder, out)
    _check(check_outputs, [(log_path, "--out"), (png_path, "--out")], overwrite=overwrite,
           inputs=_input_files(params))
    p = _load_params(params)
    if not (math.isfinite(amp) and 0 <= amp <= p.max_power_W):
        _fail(f"--amplitude: {amp:g} W is outside [0, P_max = {p.max_power_W:g} W] of '{p.name}'")
    drive = OpenLoopInput(shape=input, tcas=tuple(tca), amplitude_W=amp, freq_Hz=f_hz)

    from tcawrist.model import WristModel
    from tcawrist.sim import simulate as run
    from tcawrist.sim.integrators import IntegrationError
    from tcawrist.viz.plots import plot_result

    model = WristModel(p, links=links, plate=links)
    from tcawrist.cli.progress import progress_callback

    try:
        with progress_callback("simulating", enabled=dur / dt > 500) as cb:
            res = run(model, drive, dur, dt=dt, method=method, on_progress=cb)
    except IntegrationError as exc:
        _fail(f"the integration failed: {exc}; try --method adaptive or a shorter --dt")
    with Staged([log_path, png_path], overwrite=overwrite) as st:
        res.save(st.path(log_path))
        plot_result(res, st.path(png_path), title=f"{p.name}: {drive.label()}",
                    max_temperature_C=p.supply.max_temperature_C)
    th = res.theta * 180 / math.pi
    typer.echo(f"theta max {th.max():.2f} deg, final {th[-1]:.2f} deg; "
               f"T max {res.temperatures.max():.1f} C")
    typer.echo(f"wrote {log_path} and {png_path}")


#: The command modules; each has ``register(app)`` and imports its heavy dependencies only
#: inside its commands, so ``tcawrist --help`` stays instant.
COMMAND_MODULES = ("tcawrist.cli.show", "tcawrist.cli.track", "tcawrist.cli.audit",
                   "tcawrist.cli.identify", "tcawrist.cli.rig", "tcawrist.cli.reproduce",
                   "tcawrist.cli.sweep", "tcawrist.cli.arm",
                   "tcawrist.cli.bandwidth")


def _register_commands() -> None:
    """Attach every command module (an import error is a bug and is not hidden)."""
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).register(app)


_register_commands()


def main() -> None:
    """Entry point."""
    app()
