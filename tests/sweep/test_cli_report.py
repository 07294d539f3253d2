"""`tcawrist sweep` and `tcawrist sweep report`: one-line errors (exit 2), resume, report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import typer
from PIL import Image
from typer.testing import CliRunner

from tcawrist.cli.sweep import register
from tcawrist.sweep.report import ResultsView, make_report, summary_rows
from tcawrist.sweep.store import read_results

app = typer.Typer()
register(app)


@app.callback()
def _root() -> None:
    """Test app holding the sweep group only."""


cli = CliRunner()

STUDY = """
[study]
name = "cli"
seed = 2
samples = 4
[grid]
controller = ["pid-paper", "nmpc-ekf"]
[random.wind_factor]
dist = "uniform"
low = 1.0
high = 1.5
[errors.k]
dist = "normal"
std = 0.1
"""


def _run(*args: str) -> object:
    return cli.invoke(app, ["sweep", *args])


@pytest.fixture
def spec(tmp_path: Path) -> Path:
    f = tmp_path / "study.toml"
    f.write_text(STUDY)
    return f


def _error_line(r: object) -> str:
    lines = [x for x in r.output.splitlines() if x.strip()]  # type: ignore[attr-defined]
    assert len(lines) == 1, r.output  # type: ignore[attr-defined]
    assert lines[0].startswith("error: ")
    return lines[0]


def test_user_mistakes_exit_2_with_one_line(spec: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[random.wind_factor]\ndist = "uniform"\nlow = 2\nhigh = 1\n')
    r = _run(str(bad), "--out", str(tmp_path / "r.parquet"))
    assert r.exit_code == 2 and "random.wind_factor.high" in _error_line(r)
    assert not (tmp_path / "r.parquet").exists()
    r = _run(str(spec), "--out", str(tmp_path / "r.csv"))
    assert r.exit_code == 2 and ".parquet" in _error_line(r)
    r = _run(str(spec), "--out", str(tmp_path / "r.parquet"), "--jobs", "0")
    assert r.exit_code == 2 and "--jobs" in _error_line(r)
    r = _run(str(spec), "--out", str(tmp_path / "r.parquet"), "--jobs", "2",
             "--ray-address", "auto")
    assert r.exit_code == 2 and "--jobs" in _error_line(r)
    r = _run(str(spec))
    assert r.exit_code == 2 and "--out" in _error_line(r)
    r = _run(str(spec), "--case", "ffff", "--synthetic", "0")
    assert r.exit_code == 2 and "no case" in _error_line(r)
    r = _run(str(tmp_path / "nope.toml"), "--out", str(tmp_path / "r.parquet"))
    assert r.exit_code == 2 and "cannot read" in _error_line(r)


def test_run_resume_case_and_report(spec: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    r = _run(str(spec), "--out", str(out), "--jobs", "1", "--synthetic", "0")
    assert r.exit_code == 0, r.output
    assert "8 cases, 0 already in" in r.output and "8 case(s) run" in r.output
    t = pq.read_table(out)
    assert t.num_rows == 8 and t.column("error").null_count == 8
    # the same command again: nothing to run, nothing rewritten
    mtime = out.stat().st_mtime_ns
    r = _run("run", str(spec), "--out", str(out), "--synthetic", "0")
    assert r.exit_code == 0 and "8 already in" in r.output and "nothing to run" in r.output
    assert out.stat().st_mtime_ns == mtime
    # another spec into the same file is refused
    other = tmp_path / "other.toml"
    other.write_text(STUDY.replace("seed = 2", "seed = 3"))
    r = _run(str(other), "--out", str(out), "--synthetic", "0")
    assert r.exit_code == 2 and "another spec" in _error_line(r)
    # one case alone, by id prefix: the same row as in the study
    cid = t.column("case_id")[5].as_py()
    r = _run(str(spec), "--case", cid[:8], "--synthetic", "0")
    assert r.exit_code == 0, r.output
    row = json.loads(r.output)
    stored = t.to_pylist()[5]
    assert row["case_id"] == cid and row["theta_rmse_deg"] == stored["theta_rmse_deg"]
    # the report
    rep = tmp_path / "rep"
    r = _run("report", str(out), "--out", str(rep), "--worst", "2")
    assert r.exit_code == 0, r.output
    for name in ("report.md", "summary.csv", "distributions.png",
                 "metric_vs_parameters.png", "worst_cases.md"):
        assert (rep / name).stat().st_size > 0
    r = _run("report", str(out), "--metric", "speed")
    assert r.exit_code == 2 and "--metric" in _error_line(r)
    r = _run("report", str(tmp_path / "none.parquet"))
    assert r.exit_code == 2 and "no such results" in _error_line(r)


def test_report_numbers_and_rerun_commands(tmp_path: Path) -> None:
    from tcawrist.sweep.cases import expand
    from tcawrist.sweep.execute import LocalPool, run_study
    from tcawrist.sweep.spec import parse_spec
    from tcawrist.sweep.store import ResultStore
    from tcawrist.sweep.synthetic import SyntheticRunner, synthetic_resolve

    spec = parse_spec(STUDY.replace("samples = 4", "samples = 10"))
    study = expand(spec, synthetic_resolve)
    first_pid = study.cases[0]
    runner = SyntheticRunner(fail_when=tuple(first_pid.inputs.items()))
    out = tmp_path / "r.parquet"
    meta = study.metadata("my study.toml")
    with ResultStore(out, meta) as store, LocalPool(1) as pool:
        run_study(study.cases, store, pool, runner)
        store.compact([c.id for c in study.cases])
    files = make_report(out, tmp_path / "rep", worst=3)
    view = ResultsView.of(read_results(out))
    assert "wind_factor" in view.inputs and "theta_rmse_deg" in view.metrics
    assert "wind_factor" not in view.metrics and "sample" not in view.metrics
    ctrl = np.array(view.strings("controller"))
    x = view.numbers("topview_rmse_deg")
    pid = x[ctrl == "pid-paper"]
    assert np.isnan(pid).sum() == 1  # the failed case
    got = {(r["controller"], r["metric"]): r for r in summary_rows(view)}
    s = got[("pid-paper", "topview_rmse_deg")]
    assert (s["cases"], s["failed"]) == (10, 1)
    assert s["median"] == pytest.approx(np.nanmedian(pid))
    assert s["p90"] == pytest.approx(np.nanpercentile(pid, 90))
    assert s["worst"] == pytest.approx(np.nanmax(pid))
    worst_md = (tmp_path / "rep" / "worst_cases.md").read_text()
    ids = view.strings("case_id")
    worst_pid = ids[int(np.flatnonzero(ctrl == "pid-paper")[np.nanargmax(pid)])]
    assert f"`tcawrist sweep 'my study.toml' --case {worst_pid}`" in worst_md
    assert f"{first_pid.id} | ValueError: synthetic failure" in worst_md
    assert "## Failed cases (1)" in worst_md
    with Image.open(tmp_path / "rep" / "distributions.png") as im:
        assert im.size[0] > 600 and im.size[1] > 300
    assert files[0].name == "report.md"
