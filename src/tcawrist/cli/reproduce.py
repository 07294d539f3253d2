"""`tcawrist reproduce`: regenerate the paper's tables and figures on the digital twin.

The tasks of :func:`tcawrist.experiments.reproduce.plan` run through the sweep executor
(:class:`tcawrist.sweep.execute.LocalPool` with ``--jobs`` workers, driven by
:func:`tcawrist.sweep.execute.run_study`), one task per batch, so that the progress count
is the number of finished tasks.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register", "executor_runner"]


class _Collected:
    """An in-memory result store for :func:`~tcawrist.sweep.execute.run_study`: keeps the
    typed result of each finished task and reports it."""

    path = Path("<memory>")

    def __init__(self, on_row: Any = None) -> None:
        self.rows: dict[str, Mapping[str, Any]] = {}
        self._on_row = on_row

    def status(self) -> dict[str, str | None]:
        """Ids already held (none: a reproduction always runs every task)."""
        return {}

    def add(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """Keep the rows of a finished batch."""
        for row in rows:
            self.rows[row["case_id"]] = row
            if self._on_row is not None:
                self._on_row(row)

    def flush(self) -> None:
        """Nothing to write."""


def executor_runner(jobs: int) -> Any:
    """A task runner for :func:`tcawrist.experiments.reproduce.reproduce` on a local pool
    of ``jobs`` workers (the sweep executor).

    Raises
    ------
    RuntimeError
        If a task failed (its error text is in the message).
    """

    def run(tasks: Sequence[Any], out: Path | None, on_done: Any) -> list[Any]:
        from tcawrist.experiments.reproduce import task_runner
        from tcawrist.model import WristModel
        from tcawrist.params import load
        from tcawrist.sweep.cases import Case
        from tcawrist.sweep.execute import LocalPool, run_study

        # warm the compiled-model cache once, so that workers do not all compile at start
        WristModel(load("paper"))
        by_id = {f"{i:03d}-{t.name}": t for i, t in enumerate(tasks)}
        cases = [Case(cid, i, {"task": t.name}, (t, None if out is None else str(out)))
                 for i, (cid, t) in enumerate(by_id.items())]
        finished = 0

        def on_row(row: Mapping[str, Any]) -> None:
            nonlocal finished
            finished += 1
            if on_done is not None and row.get("error") is None:
                on_done(by_id[row["case_id"]], row["result"], finished, len(cases))

        store = _Collected(on_row)
        with LocalPool(jobs) as pool:
            run_study(cases, store, pool, task_runner, batch_target_s=0.0)
        failed = [f"{cid}: {r['error']}" for cid, r in store.rows.items() if r.get("error")]
        missing = [cid for cid in by_id if cid not in store.rows]
        if failed or missing:
            raise RuntimeError("reproduce: tasks failed: " + "; ".join(failed + missing))
        return [store.rows[cid]["result"] for cid in by_id]

    return run


def _robustness_section(out: Path, samples: int, jobs: int) -> None:
    """Run the robustness study (resumable, under ``out/robustness``) and append its section
    to report.md, report.html and results.json (every number predicted: out of sample)."""
    import json

    from tcawrist.cli.progress import make_progress
    from tcawrist.sweep.robustness import format_tables, run_study_set, summarize

    folder = out / "robustness"
    with make_progress(unit="cases") as pb:
        bar = pb.add_task("robustness study", total=0)
        tables = run_study_set(folder, samples=samples, jobs=jobs,
                               on_progress=lambda d, n: pb.update(bar, completed=d, total=n))
    s = summarize(tables)
    md = ["", "## Robustness on plants the controllers do not know (predicted ᵖ)", "",
          f"{samples} perturbed plants per trajectory (circle, square, star) and airflow "
          f"(still, λ x 1.5): {6 * samples} plants, each of k, c, λ, C_th scaled by an "
          "independent uniform factor in [0.7, 1.3]; 0.2° IMU noise; the thermal guard for "
          "a 30 % model error for every controller; metrics after the 30 s lead-in. "
          "docs/robust_control.md describes the study.", "",
          format_tables(s, str(folder)), ""]
    with (out / "report.md").open("a") as fh:
        fh.write("\n".join(md))
    res = json.loads((out / "results.json").read_text())
    res["robustness"] = {
        "samples_per_condition": samples, "provenance": "predicted",
        "stats": {f"{c}/{k}/{m}": list(v) for (c, k, m), v in s.stats.items()},
        "wins": {f"{c}/{p}": v for (c, p), v in s.wins.items()},
        "max_true_temperature_C": s.max_true_temperature_C,
        "t_max_violations": s.t_max_violations, "failed": s.failed,
        "worst": {c: {"case_id": w[0], "study": w[1], "topview_rmse_deg": w[2]}
                  for c, w in s.worst.items()}}
    (out / "results.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    from tcawrist.experiments.report import _html

    (out / "report.html").write_text(_html((out / "report.md").read_text(), out))


def _arm_section(out: Path, quick: bool, jobs: int) -> None:
    """PID per module against the whole-arm NMPC (every number predicted: out of sample),
    appended to report.md/html and results.json."""
    import dataclasses
    import json

    from tcawrist.experiments.arm import arm_report, format_arm_report
    from tcawrist.experiments.report import _html

    typer.echo("arm: PID per module and the whole-arm NMPC ...", err=True)
    rep = arm_report(quick=quick, jobs=jobs)
    with (out / "report.md").open("a") as fh:
        fh.write("\n\n## The multi-segment arm (predicted ᵖ)\n\n" + format_arm_report(rep)
                 + "\n")
    res = json.loads((out / "results.json").read_text())
    res["arm"] = {"provenance": "predicted", "quick": rep.quick, "model": rep.model,
                  "rows": [dataclasses.asdict(r) for r in rep.rows],
                  "sweep": None if rep.sweep is None else dataclasses.asdict(rep.sweep)}
    (out / "results.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    (out / "report.html").write_text(_html((out / "report.md").read_text(), out))


def register(app: typer.Typer) -> None:
    """Add the `reproduce` command."""

    @app.command()
    def reproduce(
        quick: Annotated[bool, typer.Option("--quick", help="Shorter runs and a smaller "
                                            "matrix (every table still filled).")] = False,
        out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("reproduction"),
        jobs: Annotated[int, typer.Option("--jobs", help="Worker processes (default: all "
                                          "cores).")] = 0,
        robustness: Annotated[int | None, typer.Option(
            "--robustness", help="Perturbed plants per trajectory and airflow in the "
            "robustness section (default: 34 = 204 plants, 0 with --quick; 0 leaves the "
            "section out).")] = None,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace the report, results and figures of an earlier run in "
            "--out (its robustness cases are resumed, not recomputed).")] = False,
        arm: Annotated[bool | None, typer.Option(
            "--arm/--no-arm", help="The three-module arm section (default: on, off with "
            "--quick).")] = None,
    ) -> None:
        """Regenerate the paper's tables and figures on the digital twin.

        Runs every experiment (model validation, workspace, bandwidth, tracking matrix, mini
        wrist, audit, plausibility, and beyond the paper active cooling with fans) and writes
        report.md, report.html, results.json, fans.json, figures/ and logs/ into --out, with
        the paper's numbers beside ours.
        """
        import time

        from tcawrist.cli.progress import make_progress
        from tcawrist.experiments.report import write_report
        from tcawrist.experiments.reproduce import plan
        from tcawrist.experiments.reproduce import reproduce as run

        if jobs < 0:
            typer.secho("error: --jobs must be >= 0", fg="red", err=True)
            raise typer.Exit(2)
        from tcawrist.cli.outputs import OutputError, check_folder, check_outputs

        try:  # an earlier run's report is never replaced without --overwrite
            check_folder(out)
            check_outputs([(out / name, "--out") for name in
                           ("report.md", "report.html", "results.json", "fans.json")],
                          overwrite=overwrite)
        except OutputError as exc:
            typer.secho(f"error: {exc}", fg="red", err=True)
            raise typer.Exit(2) from None
        samples = (0 if quick else 34) if robustness is None else robustness
        if not 0 <= samples <= 10_000:
            typer.secho(f"error: --robustness must be in 0..10000, got {samples}", fg="red",
                        err=True)
            raise typer.Exit(2)
        n = jobs or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                     else (os.cpu_count() or 1))
        t0 = time.perf_counter()
        total = len(plan(quick))
        with make_progress(unit="tasks") as pb:
            bar = pb.add_task("experiments", total=total)

            def done(task: Any, result: Any, finished: int, of: int) -> None:
                pb.update(bar, completed=finished,
                          description=f"{task.name} ({result.wall_s:.1f} s)")

            res = run(out, quick=quick, jobs=n, run_tasks=executor_runner(n), on_done=done)
        path = write_report(res, out)
        if samples > 0:
            _robustness_section(out, samples, n)
        if (not quick) if arm is None else arm:
            _arm_section(out, quick, n)
        wall = time.perf_counter() - t0
        typer.echo(f"wrote {path}, {out / 'report.html'}, {out / 'results.json'} "
                   f"({wall:.0f} s, {n} jobs)")
