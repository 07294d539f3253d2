"""A study killed with SIGKILL mid-way resumes with the same command: each case once."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tcawrist.sweep.cases import expand
from tcawrist.sweep.execute import is_timing_column, run_batch
from tcawrist.sweep.spec import load_spec
from tcawrist.sweep.store import read_results
from tcawrist.sweep.synthetic import SyntheticRunner, synthetic_resolve

SPEC = """
[study]
name = "killme"
seed = 9
samples = {samples}
[base]
trajectory_options = {{ radius_deg = 15, period_s = 10 }}
lead_in_s = 2
[grid]
controller = ["pid-paper", "nmpc-ekf"]
seed = [0, 1]
[random.wind_factor]
dist = "uniform"
low = 1.0
high = 1.5
[errors.k]
dist = "normal"
std = 0.1
per_tca = true
"""


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, COLUMNS="100")
    return subprocess.Popen([sys.executable, "-m", "tcawrist.cli.sweep", *args], cwd=cwd,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


def _kill_when(proc: subprocess.Popen, parts: Path, n_parts: int, timeout: float) -> None:
    """SIGKILL the study's process once ``n_parts`` part files exist, then its workers."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if parts.is_dir() and len(list(parts.glob("part-*.parquet"))) >= n_parts:
            break
        if proc.poll() is not None:
            pytest.fail(f"the study ended before it could be killed:\n{proc.stdout.read()}")
        time.sleep(0.01)
    else:
        proc.kill()
        pytest.fail("no part file appeared in time")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # the orphaned pool workers of that session


ARM_SPEC = """
[study]
name = "killme-arm"
seed = 9
samples = {samples}
[arm]
modules = 1
trajectory = "circle"
trajectory_options = {{ radius_mm = 5, period_s = 20 }}
lead_in_s = 1
[grid]
controller = ["pid-paper", "pid-tuned"]
[random.extra_payload_kg]
dist = "uniform"
low = 0.0
high = 0.01
[errors.k]
dist = "uniform"
low = -0.2
high = 0.2
"""


def _kill_and_resume(tmp_path: Path, extra: list[str], runner: object,
                     resolve: object, samples: int, text: str = SPEC) -> None:
    spec = tmp_path / "kill.toml"
    spec.write_text(text.format(samples=samples))
    out = tmp_path / "res.parquet"
    parts = tmp_path / "res.parquet.parts"
    args = [spec.name, "--out", out.name, "--jobs", "2", *extra]
    study = expand(load_spec(spec), resolve)
    n = len(study.cases)

    proc = _start(args, tmp_path)
    assert proc.returncode is None
    _kill_when(proc, parts, 1, timeout=120)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()  # killed before compaction
    partial = read_results(out)
    done = partial.column("case_id").to_pylist()
    assert 0 < len(done) < n and len(set(done)) == len(done)

    proc = _start(args, tmp_path)
    log, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, log
    assert f"{n} cases, {len(done)} already in {out.name}, {n - len(done)} to run" in log

    table = pq.read_table(out)
    ids = table.column("case_id").to_pylist()
    assert ids == [c.id for c in study.cases]  # every case exactly once, in study order
    assert not parts.exists()
    assert table.column("error").null_count == n
    # identical values to the same cases run here, in one process
    cols = [c for c in table.column_names if not is_timing_column(c)]
    got = {r["case_id"]: r for r in table.select(cols).to_pylist()}
    check = study.cases[:: max(1, n // 6)] if resolve is None else study.cases
    ref = run_batch(runner, [(c.id, dict(c.inputs), c.payload) for c in check])
    assert len(ref) >= 6
    for r in ref:
        assert {k: v for k, v in r.items() if k in cols} == got[r["case_id"]]


def test_kill_9_then_resume_gives_each_case_once(tmp_path: Path) -> None:
    # 40 cases of 75 ms on 2 workers: killed at the first flush (1 s), before the end (1.5 s).
    # The reference runs without the cost: it changes no metric.
    _kill_and_resume(tmp_path, ["--synthetic", "0.075"], SyntheticRunner(), synthetic_resolve,
                     samples=10)


@pytest.mark.slow
def test_kill_9_then_resume_closed_loop(tmp_path: Path) -> None:
    from tcawrist.sweep.cases import run_scenario

    # 160 short closed loops (12 s of plant time, ~0.04 s each on 2 workers: ~3 s): the kill
    # at the first flush (~1 s) comes mid-study even on a fast machine
    _kill_and_resume(tmp_path, [], run_scenario, None, samples=40)


@pytest.mark.slow
def test_kill_9_then_resume_an_arm_study(tmp_path: Path) -> None:
    from tcawrist.sweep.cases import run_scenario

    # 80 one-module arm runs (21 s of plant time, ~0.1 s each on 2 workers: ~4 s)
    _kill_and_resume(tmp_path, [], run_scenario, None, samples=40, text=ARM_SPEC)
