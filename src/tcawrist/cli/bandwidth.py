"""`tcawrist bandwidth`: the closed-loop bandwidth of a circle beside its physical limit.

The search of the reproduction (:func:`tcawrist.experiments.tracking.bandwidth_search`):
the highest frequency at which the closed loop keeps the top-view error of the circle of
``--amplitude`` within ``--tolerance`` over its second cycle, by bisection in
log-frequency, printed beside the audit's physical limit for the same criterion (linear
programming over every admissible input: passive, and with fans under ``--fans``).

Heavy imports live inside the command so that ``tcawrist --help`` stays instant.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from tcawrist.cli.track import TWIN_OF_MODEL, load_params_option
from tcawrist.params import MAX_FAN_GAIN

__all__ = ["register", "AMPLITUDE_RANGE_DEG", "FREQUENCY_RANGE_HZ", "PRECISION_RANGE"]

#: Accepted circle sizes (deg): the audit's range.
AMPLITUDE_RANGE_DEG = (0.0, 60.0)
#: Accepted search bracket (Hz): at the 0.1 s control period a circle of 1 Hz has 10
#: samples per turn; below 1 mHz two cycles last more than half an hour.
FREQUENCY_RANGE_HZ = (1e-3, 1.0)
#: Accepted relative precision of the bisection (the bracket ``f_hi / f_lo - 1`` it stops at).
PRECISION_RANGE = (0.005, 0.5)
def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _hz(f: float | None) -> str:
    if f is None:
        return "–"
    return f"{f:.4f} Hz" if f > 0 else "0 (unreachable)"


def register(app: typer.Typer) -> None:
    """Add the ``bandwidth`` command to ``app``."""

    @app.command()
    def bandwidth(
        plant: Annotated[str, typer.Option(
            "--plant", help=f"Plant parameters: {TWIN_OF_MODEL} (the model's set plus the "
            "twin's unmodelled effects), a preset or a TOML file.")] = TWIN_OF_MODEL,
        model: Annotated[str, typer.Option(
            "--model", help="Controller's model parameters: preset or TOML file.")
        ] = "calibrated",
        controller: Annotated[str, typer.Option(
            "--controller", help="nmpc (alias of nmpc-adaptive), nmpc-ekf, nmpc-paper, "
            "pid-tuned or pid-paper (alias pid); with --fans its fan variant runs.")
        ] = "nmpc",
        fans: Annotated[bool, typer.Option(
            "--fans", help="Fans as control inputs: the controller's fan variant on a model "
            "and plant with a \\[fan] section, against the fan-limited physical bound. "
            "Without it both sets lose their fans (passive cooling).")] = False,
        fan_gain: Annotated[float | None, typer.Option(
            "--fan-gain", help=f"The fan gain g_max in [0, {MAX_FAN_GAIN:g}] of model and plant "
            "(their \\[fan] "
            "max_gain replaced; a set without \\[fan] gets the documented defaults, "
            "docs/fans.md); implies --fans.")] = None,
        amplitude: Annotated[float, typer.Option(
            "--amplitude", help="Bending angle theta of the circle (deg), in (0, 60).")
        ] = 15.0,
        tolerance: Annotated[float, typer.Option(
            "--tolerance", help="Largest top-view error over the second cycle (deg), in "
            "(0, amplitude].")] = 3.0,
        f_min: Annotated[float, typer.Option(
            "--f-min", help="Lower end of the search (Hz), at least 0.001.")] = 0.005,
        f_max: Annotated[float, typer.Option(
            "--f-max", help="Upper end of the search (Hz), at most 1.")] = 0.2,
        precision: Annotated[float, typer.Option(
            "--precision", help="Relative width of the final bracket, 0.005-0.5 (0.05: the "
            "found frequency is within 5 % below the closed loop's limit).")] = 0.05,
        json_out: Annotated[Path | None, typer.Option(
            "--json", help="Also write the result as JSON here (.json).")] = None,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace an existing --json file (never an input).")] = False,
    ) -> None:
        """Closed-loop bandwidth of a circle, beside the physical limit no controller beats.

        Each trial holds the circle's first pose for 30 s, then runs two cycles of the
        circle theta = --amplitude, phi = 2 pi f t; it passes when the top-view error stays
        within --tolerance over the second cycle. The physical limit is the audit's linear
        programme for the same criterion on the plant's parameter set (the model's set for
        twin-of-model): passive, and with fans of the plant's gain under --fans.
        """
        import json

        from rich.console import Console
        from rich.table import Table

        from tcawrist.cli.outputs import OutputError, Staged, check_outputs

        lo_a, hi_a = AMPLITUDE_RANGE_DEG
        if not (math.isfinite(amplitude) and lo_a < amplitude < hi_a):
            _fail(f"--amplitude: must be in ({lo_a:g}, {hi_a:g}) deg, got {amplitude:g}")
        if not (math.isfinite(tolerance) and 0 < tolerance <= amplitude):
            _fail(f"--tolerance: must be in (0, --amplitude = {amplitude:g}] deg, got "
                  f"{tolerance:g}")
        lo_f, hi_f = FREQUENCY_RANGE_HZ
        for opt, v in (("--f-min", f_min), ("--f-max", f_max)):
            if not (math.isfinite(v) and lo_f <= v <= hi_f):
                _fail(f"{opt}: must be in [{lo_f:g}, {hi_f:g}] Hz, got {v:g}")
        if not f_min < f_max:
            _fail(f"--f-min {f_min:g} Hz must be below --f-max {f_max:g} Hz")
        lo_p, hi_p = PRECISION_RANGE
        if not (math.isfinite(precision) and lo_p <= precision <= hi_p):
            _fail(f"--precision: must be in [{lo_p:g}, {hi_p:g}], got {precision:g}")
        fans = fans or fan_gain is not None  # a fan gain means fans
        gain = None
        if fan_gain is not None:
            from tcawrist.analysis.fans import check_fan_gain

            try:
                gain = check_fan_gain(fan_gain, "--fan-gain")
            except ValueError as exc:
                _fail(str(exc))
        from tcawrist.experiments.fans import (
            FanVariantError,
            fan_variant,
            is_fan_kind,
            with_fans,
            without_fans,
        )
        from tcawrist.experiments.scenario import ControllerKind, twin_of

        try:
            kind = ControllerKind.parse(controller)
        except ValueError as exc:
            _fail(f"--controller: {exc}")
        if is_fan_kind(kind) and not fans:
            _fail(f"--controller: '{kind.value}' drives fans; give --fans, or a controller "
                  f"without fans")
        if fans:
            try:
                kind = fan_variant(kind)
            except FanVariantError as exc:
                _fail(f"--fans: {exc}")
        inputs = [Path(x) for x in (model, plant) if Path(x).is_file()]
        if json_out is not None:
            if json_out.suffix != ".json":
                _fail(f"--json: the result file must end in .json, got {json_out}")
            try:
                check_outputs([(json_out, "--json")], overwrite=overwrite, inputs=inputs)
            except OutputError as exc:
                _fail(str(exc))
        mp = load_params_option(model, "--model")
        pp = None if plant == TWIN_OF_MODEL else load_params_option(plant, "--plant")
        if fans:
            if gain is None:
                for opt, s in (("--model", mp), ("--plant", pp)):
                    if s is not None and s.fan is None:
                        _fail(f"--fans: the {opt} set '{s.name}' has no [fan] section; give "
                              f"--fan-gain G (0.7 is the published rigs' value, "
                              f"docs/fans.md) or a set with a [fan] section")
            mp = with_fans(mp, gain)
            pp = None if pp is None else with_fans(pp, gain)
        else:
            mp, pp = without_fans(mp), None if pp is None else without_fans(pp)
        bound_set = mp if pp is None else pp  # the physical system's nominal parameters
        plant_name = f"{mp.name}+twin" if pp is None else pp.name
        theta, tol = math.radians(amplitude), math.radians(tolerance)

        from tcawrist.analysis.audit import circle_frequency_limit_within
        from tcawrist.cli.progress import make_progress
        from tcawrist.experiments.scenario import Scenario
        from tcawrist.experiments.tracking import bandwidth_search, bandwidth_trials_bound
        from tcawrist.model import WristModel

        console = Console()
        console.print(f"bandwidth of the {amplitude:g}° circle within {tolerance:g}°: "
                      f"controller {kind.value}, model '{mp.name}', plant '{plant_name}'"
                      + (f", fans g_max = {bound_set.fan.max_gain:g}" if fans else
                         ", passive cooling"))
        bound_model = WristModel(bound_set)
        console.print("physical limit (linear programme over every admissible input) ...")
        passive = circle_frequency_limit_within(bound_model, theta, tol)
        with_fan_limit = None
        if fans:
            from tcawrist.analysis.fans import circle_frequency_limit_within_fans

            with_fan_limit = circle_frequency_limit_within_fans(
                bound_model, theta, tol, bound_set.fan.max_gain)
        limit = with_fan_limit if fans else passive
        rows: list[dict[str, Any]] = []
        t_max = (twin_of(mp) if pp is None else pp).supply.max_temperature_C
        with make_progress(unit="trials (at most)") as pb:
            bar = pb.add_task("closed-loop trials",
                              total=bandwidth_trials_bound(f_min, f_max, precision))

            def on_trial(trial: tuple, res: Any) -> None:
                f, err, ok, fb, clips = trial
                t_true = float(res.x[:, 4:7].max())  # the wrist's three TCAs
                rows.append({"frequency_Hz": f, "max_error_deg": err, "ok": bool(ok),
                             "fallbacks": fb, "guard_clips": clips,
                             "max_true_temperature_C": t_true})
                pb.update(bar, advance=1, description=f"{f:.4f} Hz: {err:.2f}° "
                          + ("ok" if ok else "too large"))

            found, _ = bandwidth_search(mp, kind, theta_deg=amplitude,
                                        tolerance_frac=tolerance / amplitude, f_lo=f_min,
                                        f_hi=f_max, rel_tol=precision, plant=pp,
                                        on_trial=on_trial)
        est = Scenario(model=mp, controller=kind).describe()["estimator"]
        table = Table(title=f"{amplitude:g}° circle, top-view error ≤ {tolerance:g}° over the "
                            "2nd cycle")
        table.add_column("")
        table.add_column("frequency", justify="right")
        table.add_row(f"closed loop ({kind.value})", _hz(found))
        table.add_row("physical limit, passive cooling", _hz(passive))
        if fans:
            table.add_row(f"physical limit, fans g_max = {bound_set.fan.max_gain:g}",
                          _hz(with_fan_limit))
        frac = found / limit if limit and limit > 0 else None
        if frac is not None:
            table.add_row("closed loop / physical limit", f"{100 * frac:.0f} %")
        console.print(table)
        trials = Table(title="trials")
        for col in ("f (Hz)", "max error (°)", "within", "max true T (°C)", "fallbacks",
                    "guard clips"):
            trials.add_column(col, justify="right")
        for r in sorted(rows, key=lambda r: r["frequency_Hz"]):
            trials.add_row(f"{r['frequency_Hz']:.4f}", f"{r['max_error_deg']:.3f}",
                           "yes" if r["ok"] else "no", f"{r['max_true_temperature_C']:.1f}",
                           str(r["fallbacks"]), str(r["guard_clips"]))
        console.print(trials)
        if limit is not None and found > limit:
            console.print("[yellow]note[/]: the closed loop is above the physical limit of "
                          f"'{bound_set.name}': the plant is not that set"
                          + (" (the twin's conductance grows with temperature and spreads "
                             "between TCAs, which the audit's nominal set does not)"
                             if pp is None else ""))
        if found > 0 and found * (1 + precision) ** 2 >= f_max:
            console.print(f"[yellow]note[/]: the closed loop tracked up to the top of the "
                          f"search; raise --f-max (now {f_max:g} Hz) to look further")
        console.print(f"controller {kind.value} (estimator: {est}), model {mp.name}, plant "
                      f"{plant_name}; T_max {t_max:g} °C, hottest trial "
                      f"{max((r['max_true_temperature_C'] for r in rows), default=math.nan):.1f}"
                      " °C")
        if json_out is not None:
            doc = {"command": "bandwidth", "controller": kind.value, "estimator": est,
                   "model": mp.name, "plant": plant_name, "fans": fans,
                   "fan_gain": bound_set.fan.max_gain if fans else None,
                   "amplitude_deg": amplitude, "tolerance_deg": tolerance,
                   "search": {"f_min_Hz": f_min, "f_max_Hz": f_max, "precision": precision,
                              "cycles": 2.0, "lead_in_s": 30.0},
                   "frequency_Hz": found, "physical_limit_passive_Hz": passive,
                   "physical_limit_fans_Hz": with_fan_limit,
                   "fraction_of_physical_limit": frac,
                   "physical_limit_params": bound_set.name, "max_temperature_C": t_max,
                   "trials": rows}
            with Staged([json_out], overwrite=overwrite) as st:
                st.path(json_out).write_text(json.dumps(doc, indent=2, allow_nan=True) + "\n")
            console.print(f"wrote {json_out}")

