"""`tcawrist reproduce`: regenerate the paper's tables and figures on the digital twin."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add the `reproduce` command."""

    @app.command()
    def reproduce(
        quick: Annotated[bool, typer.Option("--quick", help="Shorter runs and a smaller "
                                            "matrix (every table still filled).")] = False,
        out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("reproduction"),
        jobs: Annotated[int, typer.Option("--jobs", help="Worker processes (default: all "
                                          "cores).")] = 0,
    ) -> None:
        """Regenerate the paper's tables and figures on the digital twin.

        Runs every experiment (model validation, workspace, bandwidth, tracking matrix, mini
        wrist, audit) and writes report.md, report.html, results.json, figures/ and logs/
        into --out, with the paper's numbers beside ours.
        """
        import os
        import time

        from tcawrist.cli.progress import make_progress
        from tcawrist.experiments.report import write_report
        from tcawrist.experiments.reproduce import plan
        from tcawrist.experiments.reproduce import reproduce as run

        if jobs < 0:
            typer.secho("error: --jobs must be >= 0", fg="red", err=True)
            raise typer.Exit(2)
        n = jobs or (os.cpu_count() or 1)
        t0 = time.perf_counter()
        total = len(plan(quick))
        with make_progress(unit="tasks") as pb:
            task = pb.add_task("experiments", total=total)

            def done(t, data) -> None:  # noqa: ANN001
                pb.update(task, advance=1, description=f"{t.key} ({data['wall_s']:.1f} s)")

            res = run(out, quick=quick, jobs=n, on_done=done)
        wall = time.perf_counter() - t0
        path = write_report(res, out, wall, quick, n)
        typer.echo(f"wrote {path}, {out / 'report.html'}, {out / 'results.json'} "
                   f"({wall:.0f} s, {n} jobs)")
