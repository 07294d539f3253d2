"""Executors: one row per case, failures recorded, dead workers isolated, pool == Ray."""

from __future__ import annotations

import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tcawrist.sweep.cases import expand
from tcawrist.sweep.execute import (
    LocalPool,
    RayCluster,
    StudyMismatchError,
    is_timing_column,
    run_batch,
    run_study,
    worker_environment,
)
from tcawrist.sweep.spec import load_spec, parse_spec
from tcawrist.sweep.store import ResultStore
from tcawrist.sweep.synthetic import SyntheticRunner, synthetic_resolve

GRID = """
[study]
seed = 4
samples = 5
[grid]
controller = ["pid-paper", "nmpc-ekf"]
seed = [0, 1, 2]
[errors.k]
dist = "uniform"
low = -0.2
high = 0.2
"""


def _synthetic_study():  # noqa: ANN202
    return expand(parse_spec(GRID), synthetic_resolve)


def _deterministic(table) -> dict[str, dict]:  # noqa: ANN001
    """Rows by case id without the timing columns."""
    cols = [c for c in table.column_names if not is_timing_column(c)]
    return {r["case_id"]: r for r in table.select(cols).to_pylist()}


def test_timing_columns() -> None:
    assert all(is_timing_column(c) for c in ("case_wall_s", "wall_s", "solve_ms_median",
                                             "solve_ms_p99", "solve_time_median_s"))
    assert not any(is_timing_column(c) for c in ("dt_s", "lead_in_s", "duration_s",
                                                 "theta_rmse_deg", "t_max_violations"))


def test_run_batch_records_errors_and_keeps_going() -> None:
    runner = SyntheticRunner(fail_when=(("seed", 1),))
    tasks = [("a", {"seed": 0}, {"seed": 0}), ("b", {"seed": 1}, {"seed": 1}),
             ("c", {"seed": 2}, {"seed": 2})]
    rows = run_batch(runner, tasks)
    assert [r["case_id"] for r in rows] == ["a", "b", "c"]
    assert rows[1]["error"] == "ValueError: synthetic failure for seed = 1"
    assert "theta_rmse_deg" not in rows[1] and rows[0]["error"] is None
    assert rows[0]["theta_rmse_deg"] > 0 and rows[2]["theta_rmse_deg"] > 0
    bad = run_batch(lambda p: 3, [("d", {}, None)])
    assert bad[0]["error"].startswith("TypeError: the runner returned a int")


@pytest.fixture(scope="module")
def pool():  # noqa: ANN201
    """Two local workers shared by the tests of this module."""
    with LocalPool(2) as p:
        yield p


def test_pool_study_with_failures_and_a_dead_worker(pool: LocalPool, tmp_path: Path) -> None:
    study = _synthetic_study()
    n = len(study.cases)
    assert n == 30
    runner = SyntheticRunner(cost_s=0.01, fail_when=(("seed", 1),))
    victim = study.cases[7]
    crash = SyntheticRunner(cost_s=0.01, fail_when=runner.fail_when,
                            crash_when=tuple(victim.inputs.items()))
    out = tmp_path / "r.parquet"
    with ResultStore(out) as store:
        res = run_study(study.cases, store, pool, crash, batch_target_s=0.05)
        store.compact([c.id for c in study.cases])
    assert (res.total, res.computed, res.skipped, res.interrupted) == (n, n, 0, False)
    t = pq.read_table(out)
    ids = t.column("case_id").to_pylist()
    assert ids == [c.id for c in study.cases]  # every case once, in study order
    rows = {r["case_id"]: r for r in t.to_pylist()}
    # the case that kills its worker is recorded after being run alone; the others are fine
    assert rows[victim.id]["error"].startswith("WorkerLost: the worker died running this")
    failed = [c for c in study.cases if c.inputs["seed"] == 1 and c.id != victim.id]
    assert all(rows[c.id]["error"] == "ValueError: synthetic failure for seed = 1"
               for c in failed)
    ok = [c for c in study.cases if c.inputs["seed"] != 1 and c.id != victim.id]
    assert all(rows[c.id]["error"] is None and rows[c.id]["theta_rmse_deg"] > 0 for c in ok)
    assert res.failed == len(failed) + 1  # the victim counts as failed
    # values equal those of the runner called here
    ref = run_batch(runner, [(c.id, dict(c.inputs), c.payload) for c in ok[:3]])
    for r in ref:
        assert rows[r["case_id"]]["theta_rmse_deg"] == r["theta_rmse_deg"]
    assert res.batches < n + 8  # small cases were batched


def test_pool_workers_run_one_blas_thread(pool: LocalPool, tmp_path: Path) -> None:
    study = expand(parse_spec("[grid]\nseed = [0, 1, 2, 3]\n"), synthetic_resolve)
    with ResultStore(tmp_path / "env.parquet") as store:
        run_study(study.cases, store, pool, worker_environment)
        t = store.read()
    assert set(t.column("OMP_NUM_THREADS").to_pylist()) == {"1"}
    assert set(t.column("OPENBLAS_NUM_THREADS").to_pylist()) == {"1"}


def test_resume_runs_only_missing_cases(pool: LocalPool, tmp_path: Path) -> None:
    study = _synthetic_study()
    out = tmp_path / "r.parquet"
    seen: list[int] = []

    class Interrupting:
        """An executor that stops the study (like Ctrl-C) after some batches."""

        def __init__(self) -> None:
            self.inner = LocalPool(1)  # aborted by the interruption
            self.workers = 1

        def submit(self, runner, tasks):  # noqa: ANN001, ANN202
            return self.inner.submit(runner, tasks)

        def wait(self, handles, timeout):  # noqa: ANN001, ANN202
            done = self.inner.wait(handles, timeout)
            seen.append(len(done))
            if len(seen) > 4:
                raise KeyboardInterrupt
            return done

        def result(self, handle):  # noqa: ANN001, ANN202
            return self.inner.result(handle)

        def close(self, abort=False):  # noqa: ANN001, ANN202
            self.inner.close(abort)

    runner = SyntheticRunner(cost_s=0.02)
    with ResultStore(out) as store:
        first = run_study(study.cases, store, Interrupting(), runner, batch_target_s=0.1)
    assert first.interrupted and 0 < first.computed < len(study.cases)
    with ResultStore(out) as store:
        second = run_study(study.cases, store, pool, runner)
        store.compact([c.id for c in study.cases])
    assert second.skipped == first.computed
    assert second.computed == len(study.cases) - first.computed
    t = pq.read_table(out)
    assert t.column("case_id").to_pylist() == [c.id for c in study.cases]
    with ResultStore(out) as store:
        third = run_study(study.cases, store, pool, runner)
    assert (third.computed, third.skipped) == (0, len(study.cases))


def test_retry_failed_and_foreign_results(pool: LocalPool, tmp_path: Path) -> None:
    study = expand(parse_spec("[grid]\nseed = [0, 1, 2]\n"), synthetic_resolve)
    out = tmp_path / "r.parquet"
    with ResultStore(out) as store:
        run_study(study.cases, store, pool, SyntheticRunner(fail_when=(("seed", 2),)))
        res = run_study(study.cases, store, pool, SyntheticRunner(), retry_failed=True)
        assert res.computed == 1
        t = store.read([c.id for c in study.cases])
    assert t.column("error").to_pylist() == [None, None, None]
    other = expand(parse_spec("[grid]\nseed = [5]\n"), synthetic_resolve)
    with ResultStore(out) as store, pytest.raises(StudyMismatchError, match="another spec"):
        run_study(other.cases, store, pool, SyntheticRunner())


SMALL = """
[study]
seed = 3
samples = 2
[base]
controller = "pid-paper"
imu_noise_deg = 0.2
trajectory_options = { radius_deg = 15, period_s = 10 }
lead_in_s = 2
[grid]
seed = [0, 1]
[errors.lambda]
dist = "normal"
std = 0.1
per_tca = true
"""


@pytest.fixture(scope="module")
def ray_local():  # noqa: ANN201
    """A local Ray cluster on loopback for this module, stopped at the end."""
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             _node_ip_address="127.0.0.1")
    yield ray
    ray.shutdown()


def _pool_vs_ray(study, pool: LocalPool, tmp_path: Path) -> dict:  # noqa: ANN001
    n = len(study.cases)
    tables = {}
    for name, make in (("pool", lambda: pool), ("ray", RayCluster)):
        out = tmp_path / f"{name}.parquet"
        with ResultStore(out) as store:
            res = run_study(study.cases, store, make())
            store.compact([c.id for c in study.cases])
        assert res.computed == n and res.failed == 0
        tables[name] = pq.read_table(out)
    pool, ray_rows = _deterministic(tables["pool"]), _deterministic(tables["ray"])
    assert list(pool) == [c.id for c in study.cases] == list(ray_rows)
    assert pool == ray_rows
    for r in pool.values():
        assert math.isfinite(r["topview_rmse_deg"]) and r["stop_reason"] == "completed"
    return pool


@pytest.mark.slow
@pytest.mark.ray
def test_pool_and_ray_give_identical_rows(ray_local, pool: LocalPool,  # noqa: ANN001
                                          tmp_path: Path) -> None:
    spec = parse_spec(SMALL)
    study = expand(spec)
    assert len(study.cases) == 4
    rows = _pool_vs_ray(study, pool, tmp_path)
    assert ray_local.is_initialized()  # a cluster the study did not start stays up
    # the plants differ between samples and the IMU noise between seeds: so do the metrics
    assert len({r["topview_rmse_deg"] for r in rows.values()}) == 4
    # and the synthetic runner, batched, with a failure
    syn = _synthetic_study()
    runner = SyntheticRunner(cost_s=0.005, fail_when=(("seed", 2),))
    rows = {}
    for name, ex in (("pool", pool), ("ray", RayCluster())):
        with ResultStore(tmp_path / f"syn_{name}.parquet") as store:
            run_study(syn.cases, store, ex, runner, batch_target_s=0.05)
            rows[name] = _deterministic(store.read([c.id for c in syn.cases]))
    assert rows["pool"] == rows["ray"]
    assert sum(r["error"] is not None for r in rows["ray"].values()) == 10


@pytest.mark.ray
@pytest.mark.slow
def test_pool_and_ray_identical_on_a_larger_study(ray_local, pool: LocalPool,  # noqa: ANN001
                                                  spec_file: Path, tmp_path: Path) -> None:
    study = expand(load_spec(spec_file))
    assert len(study.cases) == 12
    _pool_vs_ray(study, pool, tmp_path)


ARM = """
[study]
seed = 5
samples = 2
[arm]
modules = 1
trajectory = "circle"
trajectory_options = { radius_mm = 5, period_s = 20 }
lead_in_s = 1
[grid]
controller = ["pid-tuned", "nmpc"]
[errors.lambda]
dist = "uniform"
low = -0.2
high = 0.2
"""


@pytest.mark.ray
@pytest.mark.slow
def test_pool_and_ray_identical_on_an_arm_study(ray_local, pool: LocalPool,  # noqa: ANN001
                                                tmp_path: Path) -> None:
    study = expand(parse_spec(ARM))
    assert len(study.cases) == 4 and study.spec.is_arm
    tables = {}
    for name, make in (("pool", lambda: pool), ("ray", RayCluster)):
        with ResultStore(tmp_path / f"arm_{name}.parquet") as store:
            res = run_study(study.cases, store, make())
            tables[name] = store.read([c.id for c in study.cases])
        assert res.computed == 4 and res.failed == 0
    rows = _deterministic(tables["pool"])
    assert rows == _deterministic(tables["ray"])
    assert all(r["tip_rmse_mm"] > 0 and r["stop_reason"] == "completed" for r in rows.values())
