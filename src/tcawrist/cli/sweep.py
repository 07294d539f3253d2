"""`tcawrist sweep`: robustness studies from a TOML spec; `tcawrist sweep report`.

A spec with a ``[base]`` table is a study of the wrist, one with an ``[arm]`` table a study
of the multi-segment arm (docs/sweep.md); both run, resume and report alike.

``tcawrist sweep SPEC.toml --out RESULTS.parquet`` is short for ``tcawrist sweep run ...``.
The same command resumes an interrupted study. Heavy imports live inside the commands so
that ``tcawrist --help`` stays instant.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from pathlib import Path
from typing import Annotated, Any

import click
import typer
from typer.core import TyperGroup

__all__ = ["register", "sweep_app"]


class _RunByDefault(TyperGroup):
    """A group whose first argument, when it is not a subcommand, is the spec of ``run``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


sweep_app = typer.Typer(
    cls=_RunByDefault, no_args_is_help=True,
    help="Robustness studies: many closed-loop runs of the wrist (\\[base]) or the arm (\\[arm]) "
         "from one TOML spec (docs/sweep.md). 'tcawrist sweep SPEC.toml --out R.parquet' "
         "runs or resumes a study.")


def _fail(msg: str, code: int = 2) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _one_blas_thread() -> None:
    """Run here as the workers do, with one BLAS/OpenMP thread (set before numpy is first
    imported; a no-op afterwards): ``--case`` then gives the workers' row to the last bit
    (the arm NMPC's products round differently on several threads), and the driver does not
    compete with its workers for the cores."""
    if "numpy" not in sys.modules:
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS"):
            os.environ.setdefault(var, "1")


@sweep_app.command("run")
def run(
    spec: Annotated[Path, typer.Argument(help="The study's TOML spec.")],
    out: Annotated[Path | None, typer.Option(
        "--out", help="Results file (.parquet). If it exists, the study resumes: only the "
        "missing cases run.")] = None,
    jobs: Annotated[int | None, typer.Option(
        "--jobs", "-j", help="Local worker processes (default: all CPUs). With "
        "--ray-address local: the CPUs of that cluster.")] = None,
    ray_address: Annotated[str | None, typer.Option(
        "--ray-address", help="Run on Ray: auto (this machine's cluster), local (start "
        "one here), host:port or ray://host:10001. Needs pip install 'tcawrist\\[ray]'.")
    ] = None,
    case: Annotated[str | None, typer.Option(
        "--case", help="Run only this case (id or unique prefix) here and print its row; "
        "nothing is written.")] = None,
    retry_failed: Annotated[bool, typer.Option(
        "--retry-failed", help="Also re-run the cases whose stored row has an error.")
    ] = False,
    synthetic: Annotated[float | None, typer.Option(
        "--synthetic", help="Run a synthetic stand-in case costing this many CPU seconds "
        "instead of the closed loop: measures the engine and a cluster, not a controller.")
    ] = None,
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="Validate the spec, count the cases (and those already done); "
        "run nothing.")] = False,
) -> None:
    """Run a study (or resume it): one row per case in RESULTS.parquet."""
    _one_blas_thread()
    from tcawrist.sweep.cases import expand
    from tcawrist.sweep.spec import SpecError, load_spec

    try:
        sp = load_spec(spec)
    except SpecError as exc:
        _fail(str(exc))
    if out is not None and out.suffix != ".parquet":
        _fail(f"--out: the results file must end in .parquet, got {str(out)!r}")
    if jobs is not None and jobs < 1:
        _fail(f"--jobs: must be >= 1, got {jobs}")
    if jobs is not None and ray_address not in (None, "local"):
        _fail("--jobs: a Ray cluster uses its own CPUs; give --jobs only without "
              "--ray-address or with --ray-address local")
    if synthetic is not None and not (math.isfinite(synthetic) and synthetic >= 0):
        _fail(f"--synthetic: must be >= 0 s, got {synthetic}")
    runner: Any = None
    resolve_fn: Any = None
    if synthetic is not None:
        from tcawrist.sweep.synthetic import SyntheticRunner, synthetic_resolve

        runner, resolve_fn = SyntheticRunner(cost_s=synthetic), synthetic_resolve
    try:
        study = expand(sp, resolve_fn)
    except SpecError as exc:
        _fail(f"{spec}: {exc}")
    except RuntimeError as exc:
        _fail(f"cannot build the scenarios: {exc}", 1)

    if case is not None:
        from tcawrist.sweep.execute import run_one

        try:
            c = study.find(case)
        except KeyError as exc:
            _fail(str(exc.args[0]))
        if out is not None:
            typer.echo(f"note: --out {out} is not written with --case", err=True)
        row = run_one(c, runner)
        typer.echo(json.dumps(row, indent=2, default=str, allow_nan=True))
        raise typer.Exit(1 if row.get("error") else 0)

    if out is None:
        _fail("--out: give the results file, e.g. --out RESULTS.parquet")
    from tcawrist.sweep.execute import (
        ExecutorError,
        LocalPool,
        RayCluster,
        StudyMismatchError,
        pending_cases,
        run_study,
    )
    from tcawrist.sweep.store import ResultStore, StoreError

    meta = {**study.metadata(spec), "synthetic_s": synthetic}
    try:
        store = ResultStore(out, meta)
    except StoreError as exc:
        _fail(str(exc))
    with store:
        ids = [c.id for c in study.cases]
        try:
            todo = len(pending_cases(study.cases, store, retry_failed))
        except StudyMismatchError as exc:
            _fail(f"--out: {exc}")
        dup = f" ({study.duplicates} duplicate(s) dropped)" if study.duplicates else ""
        typer.echo(f"{sp.name}: {len(ids)} cases{dup}, {len(ids) - todo} already in {out}, "
                   f"{todo} to run")
        if dry_run:
            return
        if todo == 0:
            store.compact(ids)
            typer.echo(f"nothing to run; {out} is complete")
            return
        try:
            executor: Any = (RayCluster(ray_address, num_cpus=jobs) if ray_address
                             else LocalPool(jobs))
        except ExecutorError as exc:
            _fail(str(exc))
        from tcawrist.cli.progress import make_progress

        old = signal.signal(signal.SIGTERM, _sigterm)
        try:
            with executor, make_progress("cases") as bar:
                task = bar.add_task(f"sweep ({executor.workers} workers)", total=len(ids),
                                    completed=len(ids) - todo)
                res = run_study(study.cases, store, executor, runner, retry_failed=retry_failed,
                                progress=lambda d, n: bar.update(task, completed=d))
        except StudyMismatchError as exc:
            _fail(str(exc))
        finally:
            signal.signal(signal.SIGTERM, old)
        rate = f"{res.cases_per_s:.2f} cases/s" if math.isfinite(res.cases_per_s) else ""
        if res.interrupted:
            typer.echo(f"interrupted: {res.computed} case(s) written this run, "
                       f"{res.skipped + res.computed} of {res.total} done; run the same "
                       f"command to resume", err=True)
            raise typer.Exit(130)
        store.compact(ids)
        failed = f", {res.failed} failed (see the error column)" if res.failed else ""
        typer.echo(f"{res.computed} case(s) run in {res.elapsed_s:.1f} s ({rate}){failed}; "
                   f"wrote {out}")


@sweep_app.command("report")
def report(
    results: Annotated[Path, typer.Argument(help="Results of a study (.parquet).")],
    out: Annotated[Path | None, typer.Option(
        "--out", help="Report folder (default: RESULTS_report beside the results).")
    ] = None,
    metric: Annotated[str | None, typer.Option(
        "--metric", help="Key metric for the worst cases and the trend plot (default "
        "topview_rmse_deg; tip_rmse_mm for an arm study).")] = None,
    param: Annotated[list[str], typer.Option(
        "--param", help="Swept input to plot the metric against; repeat for several "
        "(default: all swept numeric inputs).")] = [],  # noqa: B006
    worst: Annotated[int, typer.Option("--worst", help="Worst cases per controller.")] = 5,
    spec: Annotated[str | None, typer.Option(
        "--spec", help="Spec path printed in the re-run commands (default: recorded).")
    ] = None,
) -> None:
    """Distributions per controller, a median/p90/worst table, worst cases, trends."""
    from tcawrist.sweep.report import ReportError, make_report
    from tcawrist.sweep.store import StoreError

    if worst < 0:
        _fail(f"--worst: must be >= 0, got {worst}")
    folder = out if out is not None else results.with_name(results.stem + "_report")
    try:
        files = make_report(results, folder, metric=metric, params=param or None,
                            worst=worst, spec=spec)
    except (ReportError, StoreError) as exc:
        _fail(str(exc))
    typer.echo("wrote " + ", ".join(str(f) for f in files))


def register(app: typer.Typer) -> None:
    """Add the ``sweep`` command group (``sweep [run] SPEC``, ``sweep report``) to ``app``."""
    app.add_typer(sweep_app, name="sweep")


if __name__ == "__main__":
    sweep_app()
