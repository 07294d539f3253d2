"""`tcawrist audit PARAMS [--fans]`: what a parameter set can physically do.

With ``--fans`` (or ``--fan-gain G``) the audit adds the fan-limited bound of
:func:`tcawrist.analysis.fans.fan_bound` beside the passive one: the reach is unchanged (a
fan only cools, the reach is a heating limit), the circle's frequency limit within the
tolerance rises. The gain is the parameter set's ``[fan] max_gain`` unless ``--fan-gain``
gives another (which also turns ``--fans`` on).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from tcawrist.params import MAX_FAN_GAIN

__all__ = ["register", "fan_rows", "fan_json"]


def register(app: typer.Typer) -> None:
    """Add the `audit` command to the app."""

    @app.command()
    def audit(
        params: Annotated[str, typer.Argument(help="Preset name or TOML file.")],
        circle_theta: Annotated[float, typer.Option(
            "--circle-theta", help="Bending angle (deg) of the circle whose frequency limit "
            "is computed.")] = 15.0,
        json_out: Annotated[Path | None, typer.Option(
            "--json", help="Also write the report as JSON here (.json).")] = None,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace an existing --json file (never the input).")] = False,
        fans: Annotated[bool, typer.Option(
            "--fans", help="Also the limits with cooling fans (docs/fans.md): the circle's "
            "frequency limit within the tolerance with fans of the set's \\[fan] max_gain, "
            "beside the passive one, and the instant-cooling ceiling.")] = False,
        fan_gain: Annotated[float | None, typer.Option(
            "--fan-gain", help=f"Fan gain g_max in [0, {MAX_FAN_GAIN:g}] (lambda = lambda_0 "
            "(1 + g_max) at "
            "full speed) instead of the set's \\[fan] max_gain; implies --fans.")] = None,
    ) -> None:
        """What a parameter set can physically do, against the paper's claims.

        Thermal time constant, static reach under P <= P_max and T <= T_max, the physical
        tracking-frequency limit of a circle (by linear programming over all admissible
        inputs, not by trying a controller) and the power needed; the claims checked are a
        50 deg range and 0.04 Hz at 15 deg. With --fans: the same circle's limit with fans
        (reach unchanged).
        """
        from rich.console import Console
        from rich.table import Table

        from tcawrist import params as tp
        from tcawrist.analysis.audit import audit as run_audit
        from tcawrist.cli.outputs import OutputError, Staged, check_outputs

        if not 0 < circle_theta < 60:
            _fail(f"--circle-theta: must be in (0, 60) deg, got {circle_theta:g}")
        gain = None
        if fan_gain is not None:
            from tcawrist.analysis.fans import check_fan_gain

            try:
                gain = check_fan_gain(fan_gain, "--fan-gain")
            except ValueError as exc:
                _fail(str(exc))
            fans = True
        if json_out is not None:
            if json_out.suffix != ".json":
                _fail(f"--json: the report file must end in .json, got {json_out}")
            try:
                check_outputs([(json_out, "--json")], overwrite=overwrite,
                              inputs=[Path(params)] if Path(params).is_file() else [])
            except OutputError as exc:
                _fail(str(exc))
        try:
            p = tp.load(params)
        except tp.ParameterError as exc:
            _fail(str(exc))
        source = None
        if fans:
            if gain is None:
                if p.fan is None:
                    _fail(f"--fans: '{p.name}' has no [fan] section; give the gain with "
                          f"--fan-gain G (0.7 is the published rigs' value, docs/fans.md) or "
                          f"a parameter file with a [fan] section")
                gain, source = float(p.fan.max_gain), f"[fan] max_gain of '{p.name}'"
            else:
                source = "--fan-gain"
        rep = run_audit(p, circle_theta_deg=circle_theta)  # a few seconds: no progress bar
        fan_rep = None
        if fans:
            from tcawrist.analysis.fans import fan_bound

            fan_rep = fan_bound(p, gain, circle_theta_deg=circle_theta, target_Hz=None,
                                passive_limit_Hz=rep.circle_frequency_limit_within_Hz)
        t = Table(title=f"audit of '{p.name}'")
        t.add_column("quantity")
        t.add_column("value", justify="right")
        rows = [
            ("thermal time constant C_th/lambda", f"{rep.thermal_time_constant_s:.1f} s"),
            ("P_max per channel (supply V^2/R)", f"{rep.max_power_W:.2f} W"),
            ("T_max", f"{rep.max_temperature_C:.0f} °C"),
            ("admissible temperature rise", f"{rep.max_rise_K:.1f} K"),
            ("static reach, best direction", f"{rep.reach_max_deg:.2f}°"),
            ("static reach, every direction", f"{rep.reach_full_circle_deg:.2f}°"),
            ("power to hold the best-direction reach", f"{rep.hold_power_at_reach_W:.2f} W"),
            (f"frequency limit of the {rep.circle_theta_deg:g}° circle",
             f"{rep.circle_frequency_limit_Hz:.4f} Hz" if rep.circle_frequency_limit_Hz > 0
             else "unreachable"),
            (f"... within {rep.circle_tolerance_deg:g}° top-view error",
             f"{rep.circle_frequency_limit_within_Hz:.4f} Hz"),
        ]
        for r in rows:
            t.add_row(*r)
        for claim, ok in rep.claims.items():
            t.add_row(f"paper claim: {claim}", "[green]possible" if ok else "[red]impossible")
        doc = rep.as_dict()
        if fan_rep is not None:
            for r in fan_rows(fan_rep, source):
                t.add_row(*r)
            doc["fans"] = fan_json(fan_rep, source)
        Console().print(t)
        if json_out is not None:
            with Staged([json_out], overwrite=overwrite) as st:
                st.path(json_out).write_text(json.dumps(doc, indent=2) + "\n")
            typer.echo(f"wrote {json_out}")


def _hz(f: float) -> str:
    return f"{f:.4f} Hz" if f > 0 else "unreachable"


def fan_rows(rep: Any, source: str | None) -> list[tuple[str, str]]:
    """Table rows of the fan-limited bound (:class:`~tcawrist.analysis.fans.FanBoundReport`)."""
    ratio = f" ({rep.ratio:.2f}x passive)" if math.isfinite(rep.ratio) else ""
    return [
        ("with fans: static reach", "unchanged (a fan only cools)"),
        ("with fans: gain g_max", f"{rep.max_gain:g}" + (f" ({source})" if source else "")),
        (f"with fans: {rep.circle_theta_deg:g}° circle within {rep.tolerance_deg:g}° "
         f"(passive {_hz(rep.passive_limit_Hz)})", _hz(rep.fan_limit_Hz) + ratio),
        ("with fans: ceiling of any fan (instant cooling)", _hz(rep.limit_instant_cooling_Hz)),
    ]


def fan_json(rep: Any, source: str | None) -> dict[str, Any]:
    """The ``"fans"`` entry of the audit's JSON (Hz; the reach is unchanged)."""
    return {"max_gain": rep.max_gain, "gain_source": source,
            "reach_unchanged": True,
            "circle_theta_deg": rep.circle_theta_deg, "tolerance_deg": rep.tolerance_deg,
            "passive_limit_within_Hz": rep.passive_limit_Hz,
            "fan_limit_within_Hz": rep.fan_limit_Hz,
            "ratio_to_passive": rep.ratio if math.isfinite(rep.ratio) else None,
            "limit_instant_cooling_Hz": rep.limit_instant_cooling_Hz}


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)

