"""Analysis of a study's results: distributions per controller, worst cases, trends.

:func:`make_report` writes into a folder:

* ``summary.md`` / ``summary.csv``: per controller and metric, the number of cases,
  median, 90th percentile and worst value (largest; every metric is "lower is better");
* ``distributions.png``: a box plot per metric, one box per controller;
* ``metric_vs_parameters.png``: the key metric against every swept numeric input;
* ``worst_cases.md``: the worst cases of every controller and all failed cases, each with
  the command that re-runs it alone (``tcawrist sweep SPEC --case ID``);
* ``report.md``: all of it on one page.

Figures are drawn with :class:`matplotlib.figure.Figure` and the Agg canvas (no pyplot,
no global backend switch).
"""

from __future__ import annotations

import csv
import math
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from tcawrist.sweep.store import read_results, results_metadata

__all__ = ["ReportError", "ResultsView", "make_report", "summary_rows", "KEY_METRICS"]

#: Preferred key metrics, in order (the first present is used by default; an arm study's
#: rows have the tip's error in mm instead of the wrist's angles).
KEY_METRICS = ("topview_rmse_deg", "theta_rmse_deg", "topview_me_deg", "tip_rmse_mm")
_ENGINE = {"case_id", "error", "sample"}


class ReportError(ValueError):
    """The results cannot be reported as asked (message names the option)."""


@dataclass
class ResultsView:
    """Columns of a results table as numpy arrays, split into inputs and metrics.

    Attributes
    ----------
    table
        The Arrow table.
    inputs, swept, metrics
        Column names: case inputs, the inputs that vary, numeric outputs.
    spec
        The spec path recorded with the results ("" if unknown).
    """

    table: pa.Table
    inputs: list[str]
    swept: list[str]
    metrics: list[str]
    spec: str

    @classmethod
    def of(cls, table: pa.Table) -> ResultsView:
        """Classify the columns using the metadata written with the results."""
        meta = results_metadata(table)
        names = table.column_names
        inputs = [c for c in meta.get("inputs", []) if c in names]
        swept = [c for c in meta.get("swept", []) if c in names]
        metrics = [c for c in names if c not in inputs and c not in _ENGINE
                   and (pa.types.is_integer(table.schema.field(c).type)
                        or pa.types.is_floating(table.schema.field(c).type))]
        return cls(table, inputs, swept, metrics, str(meta.get("spec", "")))

    def numbers(self, col: str) -> np.ndarray:
        """A numeric column as float (null -> NaN)."""
        arr = self.table.column(col).to_numpy(zero_copy_only=False)
        return np.asarray([np.nan if v is None else v for v in arr], float)

    def strings(self, col: str) -> list[str]:
        """A column as strings (null -> "")."""
        return ["" if v is None else str(v) for v in self.table.column(col).to_pylist()]

    def groups(self) -> dict[str, np.ndarray]:
        """Row indices per controller (one group ``all`` without a controller column)."""
        if "controller" not in self.table.column_names:
            return {"all": np.arange(self.table.num_rows)}
        ctrl = np.array(self.strings("controller"))
        return {c: np.flatnonzero(ctrl == c) for c in dict.fromkeys(ctrl.tolist())}

    def failed(self) -> np.ndarray:
        """Indices of the rows with an error."""
        if "error" not in self.table.column_names:
            return np.array([], int)
        return np.flatnonzero([e is not None for e in self.table.column("error").to_pylist()])


def _pct(x: np.ndarray, q: float) -> float:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if x.size else math.nan


def summary_rows(view: ResultsView) -> list[dict[str, Any]]:
    """Per controller and metric: cases, failed, median, p90, worst (max)."""
    failed = set(view.failed().tolist())
    rows = []
    for ctrl, idx in view.groups().items():
        for m in view.metrics:
            x = view.numbers(m)[idx]
            ok = x[np.isfinite(x)]
            rows.append({"controller": ctrl, "metric": m, "cases": int(idx.size),
                         "failed": sum(int(i) in failed for i in idx),
                         "median": _pct(x, 50), "p90": _pct(x, 90),
                         "worst": float(ok.max()) if ok.size else math.nan})
    return rows


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v).replace("|", "\\|") for v in r) + " |" for r in rows]
    return "\n".join(lines)


def _rerun(spec: str, case_id: str) -> str:
    return f"tcawrist sweep {shlex.quote(spec or 'SPEC.toml')} --case {case_id}"


def _figure(n: int, ncols: int = 3, size: tuple[float, float] = (4.2, 3.2)) -> tuple[Any, list]:
    from matplotlib.figure import Figure

    ncols = max(1, min(ncols, n))
    nrows = max(1, math.ceil(n / ncols))
    fig = Figure(figsize=(size[0] * ncols, size[1] * nrows))
    # fixed margins: constrained layout costs about a second per figure of a dozen axes
    fig.subplots_adjust(left=0.08 / ncols ** 0.5, right=0.98, bottom=0.12 / nrows ** 0.5,
                        top=1 - 0.08 / nrows ** 0.5, wspace=0.3, hspace=0.45)
    axes = [fig.add_subplot(nrows, ncols, i + 1) for i in range(n)]
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    tmp.replace(path)
    return path


def _distributions(view: ResultsView, path: Path) -> Path:
    groups = view.groups()
    fig, axes = _figure(len(view.metrics))
    for ax, m in zip(axes, view.metrics, strict=True):
        x = view.numbers(m)
        data = [x[idx][np.isfinite(x[idx])] for idx in groups.values()]
        labels = list(groups)
        keep = [i for i, d in enumerate(data) if d.size]
        if keep:
            ax.boxplot([data[i] for i in keep], tick_labels=[labels[i] for i in keep],
                       showfliers=True)
        ax.set_title(m, fontsize=9)
        ax.tick_params(axis="x", labelrotation=20, labelsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    return _save(fig, path)


def _numeric_swept(view: ResultsView) -> list[str]:
    out = []
    for c in view.swept:
        t = view.table.schema.field(c).type
        if (pa.types.is_floating(t) or pa.types.is_integer(t)) and np.unique(
                view.numbers(c)[np.isfinite(view.numbers(c))]).size > 1:
            out.append(c)
    return out


def _versus(view: ResultsView, metric: str, params: list[str], path: Path) -> Path:
    fig, axes = _figure(len(params))
    y = view.numbers(metric)
    for ax, p in zip(axes, params, strict=True):
        x = view.numbers(p)
        for ctrl, idx in view.groups().items():
            ax.plot(x[idx], y[idx], "o", ms=3.5, alpha=0.7, label=ctrl)
        ax.set_xlabel(p)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
    if axes:
        axes[0].legend(fontsize=8)
    return _save(fig, path)


def make_report(results: str | Path, out: str | Path, metric: str | None = None,
                params: Sequence[str] | None = None, worst: int = 5,
                spec: str | None = None) -> list[Path]:
    """Write the report of a study (see the module docstring).

    Parameters
    ----------
    results
        The results file (its parts are read too, so an unfinished study reports).
    out
        Output folder (created).
    metric
        Key metric for worst cases and trends (default: first of :data:`KEY_METRICS`:
        ``topview_rmse_deg`` for a wrist study, ``tip_rmse_mm`` for an arm study).
    params
        Swept inputs to plot the key metric against (default: every numeric swept one).
    worst
        Worst cases listed per controller.
    spec
        Spec path printed in the re-run commands (default: the one recorded).

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    ReportError
        Unknown metric or parameter, or no rows.
    tcawrist.sweep.store.StoreError
        The results cannot be read.
    """
    view = ResultsView.of(read_results(results))
    if view.table.num_rows == 0:
        raise ReportError(f"{results}: no rows")
    if metric is None:
        metric = next((m for m in KEY_METRICS if m in view.metrics),
                      view.metrics[0] if view.metrics else None)
    if metric is None:
        raise ReportError(f"{results}: no numeric metric column (every case failed?)")
    if metric not in view.metrics:
        raise ReportError(f"--metric: {metric!r} is not a metric of {results} "
                          f"(metrics: {', '.join(view.metrics)})")
    swept_num = _numeric_swept(view)
    if params:
        bad = [p for p in params if p not in view.table.column_names]
        if bad:
            raise ReportError(f"--param: {bad[0]!r} is not a column of {results} (swept: "
                              f"{', '.join(swept_num) or 'none'})")
        plot_params = list(params)
    else:
        plot_params = swept_num
    spec = spec if spec is not None else view.spec
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    rows = summary_rows(view)
    with open(out / "summary.csv.tmp", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["controller"])
        w.writeheader()
        w.writerows(rows)
    (out / "summary.csv.tmp").replace(out / "summary.csv")
    written.append(out / "summary.csv")
    summary_md = _md_table(["controller", "metric", "cases", "failed", "median", "p90",
                            "worst"], [list(r.values()) for r in rows])

    figs = [_distributions(view, out / "distributions.png")] if view.metrics else []
    if plot_params:
        figs.append(_versus(view, metric, plot_params, out / "metric_vs_parameters.png"))
    written += figs

    y = view.numbers(metric)
    ids = view.strings("case_id")
    shown = [c for c in view.swept if c != "controller"]
    lines = [f"# Worst cases by {metric}", ""]
    for ctrl, idx in view.groups().items():
        ok = idx[np.isfinite(y[idx])]
        order = ok[np.argsort(-y[ok], kind="stable")][:worst]
        lines += [f"## {ctrl}", ""]
        lines.append(_md_table([metric, *shown, "re-run"],
                               [[float(y[i]), *(view.table.column(c)[int(i)].as_py()
                                                for c in shown),
                                 f"`{_rerun(spec, ids[i])}`"] for i in order]))
        lines.append("")
    failed = view.failed()
    lines += [f"## Failed cases ({failed.size})", ""]
    if failed.size:
        errs = view.strings("error")
        lines.append(_md_table(["case", "error", "re-run"],
                               [[ids[i], errs[i][:160], f"`{_rerun(spec, ids[i])}`"]
                                for i in failed]))
    worst_md = "\n".join(lines) + "\n"
    (out / "worst_cases.md").write_text(worst_md)
    written.append(out / "worst_cases.md")

    page = [f"# Sweep report: {Path(results).name}", "",
            f"{view.table.num_rows} cases, {failed.size} failed; spec `{spec or '?'}`; "
            f"swept: {', '.join(view.swept) or 'nothing'}.", "", "## Summary", "", summary_md,
            ""]
    page += [f"![{f.stem}]({f.name})\n" for f in figs]
    page += [worst_md.replace("# Worst", "## Worst", 1).replace("\n## ", "\n### ")]
    (out / "report.md").write_text("\n".join(page))
    written.insert(0, out / "report.md")
    return written
