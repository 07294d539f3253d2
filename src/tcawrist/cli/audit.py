"""`tcawrist audit PARAMS`: what a parameter set can physically do."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["register"]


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
    ) -> None:
        """What a parameter set can physically do, against the paper's claims.

        Thermal time constant, static reach under P <= P_max and T <= T_max, the physical
        tracking-frequency limit of a circle (by linear programming over all admissible
        inputs, not by trying a controller) and the power needed; the claims checked are a
        50 deg range and 0.04 Hz at 15 deg.
        """
        from rich.console import Console
        from rich.table import Table

        from tcawrist import params as tp
        from tcawrist.analysis.audit import audit as run_audit
        from tcawrist.cli.outputs import OutputError, Staged, check_outputs

        if not 0 < circle_theta < 60:
            _fail(f"--circle-theta: must be in (0, 60) deg, got {circle_theta:g}")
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
        rep = run_audit(p, circle_theta_deg=circle_theta)  # a few seconds: no progress bar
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
        Console().print(t)
        if json_out is not None:
            with Staged([json_out], overwrite=overwrite) as st:
                st.path(json_out).write_text(json.dumps(rep.as_dict(), indent=2) + "\n")
            typer.echo(f"wrote {json_out}")


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)

