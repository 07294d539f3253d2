"""Running a study: a local process pool by default, Ray's task API on a cluster.

The driver (:func:`run_study`) owns the results: it sends batches of cases to an executor,
writes finished rows through a :class:`~tcawrist.sweep.store.ResultStore` and never runs
a case itself. What travels to a worker is ``(case id, inputs, payload)`` with a picklable
runner; the payload is plain data (the resolved scenario: parameter sets and numbers).
CasADi functions and compiled code are never pickled: each worker builds its models from
its own cache.

* **Batches.** The first batches hold one case each; from the measured case time on, a
  batch holds enough cases to run ``batch_target_s`` (1 s) per task, but never so many
  that a worker would be left without work at the end.
* **Back-pressure.** At most two batches per worker are in flight (``ray.wait`` /
  ``concurrent.futures.wait``), so a study of a million cases does not flood the queue.
* **Threads.** Every worker runs with one BLAS/OpenMP thread (:data:`THREAD_ENV`).
* **Failures.** A case that raises gives a row with its error text; the study goes on.
  A worker that dies (segfault, out of memory) loses its batch: those cases are re-run
  one at a time, alone, and the one that kills its worker again is recorded as failed.
* **Rows.** ``case_id``, the inputs, the runner's metrics, ``error`` (null on success)
  and ``case_wall_s`` (time in the worker). The pool and Ray give the same rows except
  for timing columns (:func:`is_timing_column`).
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol

from tcawrist.sweep.cases import Case
from tcawrist.sweep.store import ResultStore

__all__ = ["THREAD_ENV", "Executor", "LocalPool", "RayCluster", "ExecutorError", "WorkerLostError",
           "StudyMismatchError", "StudyRun", "run_batch", "run_study", "pending_cases", "run_one",
           "is_timing_column", "worker_environment", "BATCH_TARGET_S"]

#: One BLAS/OpenMP thread per worker: N workers on N cores, not N x N threads.
THREAD_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}
#: Target run time of one task (s): Ray's scheduling costs about a millisecond a task.
BATCH_TARGET_S = 1.0
_FLUSH_S = 1.0


class ExecutorError(RuntimeError):
    """An executor cannot be started (message says why and what to do)."""


class WorkerLostError(RuntimeError):
    """The worker running a batch died before returning it."""


class StudyMismatchError(ValueError):
    """The results file holds cases that are not in this study."""


def is_timing_column(name: str) -> bool:
    """Whether a row column is a wall-clock measurement (differs from run to run)."""
    words = set(name.lower().replace(".", "_").split("_"))
    return bool(words & {"wall", "time", "solve"}) and bool(words & {"s", "ms"})


def worker_environment(payload: Any = None) -> dict[str, Any]:
    """The thread settings seen by the calling process (usable as a runner, for checks)."""
    return {k: os.environ.get(k) for k in THREAD_ENV}


# ----------------------------------------------------------------------- in the worker
def run_batch(runner: Callable[[Any], Mapping[str, Any]],
              tasks: Sequence[tuple[str, Mapping[str, Any], Any]]) -> list[dict[str, Any]]:
    """Run cases one after the other; every case gives one row, an exception an error row.

    Parameters
    ----------
    runner
        ``runner(payload) -> metrics`` (a flat dict of numbers/strings).
    tasks
        ``(case id, inputs, payload)`` triples.

    Returns
    -------
    list of dict
        One row per task, in order.
    """
    rows = []
    for cid, inputs, payload in tasks:
        t0 = time.perf_counter()
        error = None
        try:
            metrics = runner(payload)
            if not isinstance(metrics, Mapping):
                raise TypeError(f"the runner returned a {type(metrics).__name__}, not a dict")
        except Exception as exc:  # noqa: BLE001 - a failing case is data, not a crash
            metrics, error = {}, f"{type(exc).__name__}: {exc}".strip()
        row: dict[str, Any] = {"case_id": cid, **inputs}
        for k, v in metrics.items():
            if k in row and row[k] != v:
                row[f"out.{k}"] = v
            elif k not in row:
                row[k] = v
        row["error"] = error
        row["case_wall_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


def _pool_init() -> None:
    """Pool worker start: Ctrl-C is the driver's to handle."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(THREAD_ENV)


# ----------------------------------------------------------------------- executors
class Executor(Protocol):
    """What :func:`run_study` needs from an execution engine."""

    workers: int

    def submit(self, runner: Any, tasks: list[tuple[str, Mapping[str, Any], Any]]) -> Any:
        """Start a batch; returns a handle."""

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        """Handles that finished (at least one unless ``timeout`` passed)."""

    def result(self, handle: Any) -> list[dict[str, Any]]:
        """Rows of a finished batch; raises :class:`WorkerLostError` if its worker died."""

    def close(self, abort: bool = False) -> None:
        """Stop (``abort``: without waiting for running batches)."""


@contextmanager
def _thread_env() -> Iterator[None]:
    """Set :data:`THREAD_ENV` in this process's environment (inherited by spawned workers)."""
    old = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class LocalPool:
    """A :class:`concurrent.futures.ProcessPoolExecutor` of ``jobs`` spawned workers.

    Workers are started with the ``spawn`` method (no fork of a driver that holds threads)
    and one BLAS/OpenMP thread each; a dead worker's pool is replaced.

    Parameters
    ----------
    jobs
        Worker processes (default: the CPUs this process may use).
    """

    def __init__(self, jobs: int | None = None) -> None:
        if jobs is None:
            jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
                os.cpu_count() or 1)
        if jobs < 1:
            raise ExecutorError(f"--jobs: must be >= 1, got {jobs}")
        self.workers = jobs
        self._pool: Any = None
        self._env: Any = None

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close(abort=exc[0] is not None)

    def _ensure(self) -> Any:
        if self._pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            if self._env is None:  # kept while the pool lives: workers spawn on demand
                self._env = _thread_env()
                self._env.__enter__()

            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=_pool_init)
        return self._pool

    def submit(self, runner: Any, tasks: list[tuple[str, Mapping[str, Any], Any]]) -> Any:
        """Start a batch on the pool (replacing a broken pool first)."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            return self._ensure().submit(run_batch, runner, tasks)
        except BrokenProcessPool:
            self._discard()
            return self._ensure().submit(run_batch, runner, tasks)

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        """Finished futures."""
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as fwait

        done, _ = fwait(handles, timeout=timeout, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> list[dict[str, Any]]:
        """Rows of a finished future."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            return handle.result()
        except BrokenProcessPool as exc:
            self._discard()
            raise WorkerLostError(f"worker process died ({exc})") from None

    def _discard(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def close(self, abort: bool = False) -> None:
        """Shut the pool down; with ``abort`` terminate running workers."""
        pool, self._pool = self._pool, None
        try:
            if pool is not None:
                if abort:
                    procs = list(getattr(pool, "_processes", {}).values())
                    pool.shutdown(wait=False, cancel_futures=True)
                    for p in procs:
                        p.terminate()
                else:
                    pool.shutdown(wait=True)
        finally:
            if self._env is not None:
                self._env.__exit__(None, None, None)
                self._env = None


def _ray_batch(runner: Any, tasks: list[tuple[str, Mapping[str, Any], Any]]
               ) -> list[dict[str, Any]]:
    return run_batch(runner, tasks)


class RayCluster:
    """Batches as Ray tasks (one CPU each) on a Ray cluster.

    Parameters
    ----------
    address
        ``"auto"`` (the cluster this machine belongs to), ``"local"`` (start one here),
        ``"host:port"`` or ``"ray://host:10001"``; None uses a Ray already initialised in
        this process (e.g. by a test), or starts a local one.
    num_cpus
        CPUs of a cluster started here (``"local"``); ignored otherwise.

    Raises
    ------
    ExecutorError
        Ray is not installed or the cluster cannot be reached.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ExecutorError("--ray-address: Ray is not installed; pip install "
                                "'tcawrist[ray]'") from None
        self._ray = ray
        self._owned = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"log_to_driver": False}
            if address in (None, "local"):
                kwargs.update(address="local", include_dashboard=False, num_cpus=num_cpus)
            else:
                kwargs["address"] = address
            try:
                ray.init(**kwargs)
            except Exception as exc:  # noqa: BLE001 - Ray raises many kinds here
                raise ExecutorError(f"--ray-address {address}: cannot connect: "
                                    f"{type(exc).__name__}: {exc}") from None
            self._owned = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(_ray_batch).options(
            num_cpus=1, max_retries=0, runtime_env={"env_vars": dict(THREAD_ENV)})
        self._runner_refs: dict[int, Any] = {}
        self._inflight: set[Any] = set()

    def __enter__(self) -> RayCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close(abort=exc[0] is not None)

    def submit(self, runner: Any, tasks: list[tuple[str, Mapping[str, Any], Any]]) -> Any:
        """Start a batch as one Ray task (the runner is put in the object store once)."""
        key = id(runner)
        if key not in self._runner_refs:
            self._runner_refs[key] = (self._ray.put(runner), runner)
        ref = self._remote.remote(self._runner_refs[key][0], tasks)
        self._inflight.add(ref)
        return ref

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        """Finished tasks (``ray.wait``)."""
        done, _ = self._ray.wait(handles, num_returns=1, timeout=timeout)
        return list(done)

    def result(self, handle: Any) -> list[dict[str, Any]]:
        """Rows of a finished task; a dead worker raises :class:`WorkerLostError`."""
        self._inflight.discard(handle)
        try:
            return self._ray.get(handle)
        except self._ray.exceptions.RayError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise WorkerLostError(f"Ray task failed: {type(exc).__name__}: {first}") from None

    def close(self, abort: bool = False) -> None:
        """Cancel running tasks when aborting; shut down a cluster started here."""
        if abort:
            for ref in list(self._inflight):
                try:
                    self._ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001, S110 - best effort on the way out
                    pass
        self._inflight.clear()
        self._runner_refs.clear()
        if self._owned:
            self._ray.shutdown()
            self._owned = False


# ----------------------------------------------------------------------- the driver
@dataclass(frozen=True)
class StudyRun:
    """What one call of :func:`run_study` did.

    Attributes
    ----------
    total
        Cases of the study.
    skipped
        Cases already in the results (not run again).
    computed
        Cases run now.
    failed
        Of the computed cases, those with an error.
    elapsed_s
        Wall time of the call (s).
    interrupted
        Stopped by Ctrl-C; the rows written so far are kept and the same command resumes.
    batches
        Tasks sent to the executor.
    """

    total: int
    skipped: int
    computed: int
    failed: int
    elapsed_s: float
    interrupted: bool = False
    batches: int = 0

    @property
    def cases_per_s(self) -> float:
        """Computed cases per second of wall time."""
        return self.computed / self.elapsed_s if self.elapsed_s > 0 else math.nan


def pending_cases(cases: Sequence[Case], store: ResultStore, retry_failed: bool = False
                  ) -> list[Case]:
    """The cases of ``cases`` that ``store`` does not hold yet (with ``retry_failed``: or
    holds with an error), in study order.

    Raises
    ------
    StudyMismatchError
        The store holds case ids that are not in ``cases`` (another study's results).
    """
    stored = store.status()
    ids = {c.id for c in cases}
    foreign = [cid for cid in stored if cid not in ids]
    if foreign:
        raise StudyMismatchError(
            f"{store.path}: holds {len(foreign)} case(s) that are not in this study (e.g. "
            f"{foreign[0]}): it is the output of another spec or code version; use another "
            f"--out or remove it")
    return [c for c in cases if c.id not in stored
            or (retry_failed and stored[c.id] is not None)]


def _lost_row(case: Case, reason: str) -> dict[str, Any]:
    return {"case_id": case.id, **case.inputs,
            "error": f"WorkerLost: the worker died running this case alone ({reason})",
            "case_wall_s": math.nan}


def run_study(cases: Sequence[Case], store: ResultStore, executor: Executor,
              runner: Callable[[Any], Mapping[str, Any]] | None = None, *,
              retry_failed: bool = False, batch_target_s: float = BATCH_TARGET_S,
              progress: Callable[[int, int], None] | None = None) -> StudyRun:
    """Run the cases that are not in ``store`` yet and write one row for each.

    Parameters
    ----------
    cases
        The study's cases (see :func:`~tcawrist.sweep.cases.expand`).
    store
        Where rows go; cases already there are skipped.
    executor
        :class:`LocalPool`, :class:`RayCluster` or anything with their methods. It stays
        open when the study completes (the caller closes it) and is aborted on Ctrl-C.
    runner
        ``runner(payload) -> metrics``; default
        :func:`~tcawrist.sweep.cases.run_scenario`.
    retry_failed
        Also re-run cases whose stored row has an error (the new row replaces it).
    batch_target_s
        Run time aimed at per task (s).
    progress
        Called as ``progress(done, total)`` after each batch.

    Returns
    -------
    StudyRun
        Counts; on Ctrl-C with ``interrupted=True`` after the finished rows are written.

    Raises
    ------
    StudyMismatchError
        The store holds case ids that are not in ``cases`` (another study's results).
    """
    if runner is None:
        from tcawrist.sweep.cases import run_scenario

        runner = run_scenario
    t_start = time.perf_counter()
    todo = deque(pending_cases(cases, store, retry_failed))
    skipped = len(cases) - len(todo)
    isolate: deque[Case] = deque()
    inflight: dict[Any, tuple[list[Case], bool]] = {}
    done = computed = failed = batches = 0
    case_time = math.nan
    last_flush = time.monotonic()
    cap = 2 * executor.workers

    def batch_size() -> int:
        if math.isnan(case_time) or case_time <= 0:
            return 1
        want = max(1, math.ceil(batch_target_s / case_time))
        fair = max(1, math.ceil(len(todo) / cap))
        return min(want, fair)

    def submit(batch: list[Case], alone: bool) -> None:
        nonlocal batches
        tasks = [(c.id, dict(c.inputs), c.payload) for c in batch]
        inflight[executor.submit(runner, tasks)] = (batch, alone)
        batches += 1

    interrupted = False
    try:
        while todo or isolate or inflight:
            if isolate:
                if not inflight:  # a suspect runs with nothing else in flight
                    submit([isolate.popleft()], True)
            else:
                while todo and len(inflight) < cap:
                    n = batch_size()
                    submit([todo.popleft() for _ in range(min(n, len(todo)))], False)
            for handle in executor.wait(list(inflight), timeout=_FLUSH_S):
                batch, alone = inflight.pop(handle)
                try:
                    rows = executor.result(handle)
                except WorkerLostError as exc:
                    if alone:
                        rows = [_lost_row(batch[0], str(exc))]
                    else:
                        isolate.extend(batch)
                        continue
                store.add(rows)
                computed += len(rows)
                failed += sum(r.get("error") is not None for r in rows)
                done += len(rows)
                walls = [r["case_wall_s"] for r in rows if r.get("error") is None
                         and isinstance(r.get("case_wall_s"), float)]
                if walls:
                    mean = sum(walls) / len(walls)
                    case_time = mean if math.isnan(case_time) else 0.7 * case_time + 0.3 * mean
                if progress is not None:
                    progress(skipped + done, len(cases))
            if time.monotonic() - last_flush >= _FLUSH_S:
                store.flush()
                last_flush = time.monotonic()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        store.flush()
        if interrupted or inflight:  # stop what still runs; a finished executor stays open
            executor.close(abort=True)
    return StudyRun(total=len(cases), skipped=skipped, computed=computed, failed=failed,
                    elapsed_s=time.perf_counter() - t_start, interrupted=interrupted,
                    batches=batches)


def run_one(case: Case, runner: Callable[[Any], Mapping[str, Any]] | None = None
            ) -> dict[str, Any]:
    """Run one case in this process and return its row (``tcawrist sweep --case``)."""
    if runner is None:
        from tcawrist.sweep.cases import run_scenario

        runner = run_scenario
    return run_batch(runner, [(case.id, dict(case.inputs), case.payload)])[0]
