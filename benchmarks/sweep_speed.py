"""Benchmark: cases/s of a small study on 1 and 2 local workers and on a local Ray cluster,
and the per-case overhead of the sweep engine, so that a user can size a cluster.

The study is closed-loop runs on `calibrated` (60 s circle after a 30 s lead-in, the unit of
issue 11), PID and NMPC+EKF on perturbed twins. Each executor runs it twice: *cold*
(worker start, imports, model compilation in every worker) and *warm* (the same workers,
a fresh results file). The overhead is broken down into

* resolve: building and hashing the case's scenario in the driver (per case);
* set-up: building the models, controller and plant in a warm worker
  (``Scenario.build``, part of each case's run time);
* row: writing one row through the store (an atomic part file per flush);
* engine: scheduling, pickling and collecting one zero-cost synthetic case.

Run: ``python benchmarks/sweep_speed.py`` (``--samples 4`` for a quicker look, ``--no-ray``
without Ray). Every worker runs one BLAS thread; ``--jobs`` caps the local pool.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

SPEC = """
[study]
name = "bench"
seed = 1
samples = {samples}
[base]
model = "calibrated"
trajectory = "circle"
trajectory_options = {{ radius_deg = 20, period_s = 60 }}
lead_in_s = 30
[grid]
controller = ["pid-paper", "nmpc-ekf"]
[errors.k]
dist = "normal"
std = 0.1
per_tca = true
[errors.lambda]
dist = "lognormal"
sigma = 0.15
per_tca = true
"""


def _run(study, executor, runner=None, batch_target_s: float = 1.0):  # noqa: ANN001, ANN202
    from tcawrist.sweep.execute import run_study
    from tcawrist.sweep.store import ResultStore

    with tempfile.TemporaryDirectory() as tmp, ResultStore(Path(tmp) / "r.parquet") as store:
        res = run_study(study.cases, store, executor, runner, batch_target_s=batch_target_s)
        table = store.read()
    assert res.computed == len(study.cases) and res.failed == 0, res
    walls = [w for w in table.column("case_wall_s").to_pylist() if w is not None]
    return res, walls


def main() -> None:
    """Print cases/s per executor and the overhead per case."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=8, help="random plants (x 2 controllers)")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray cluster")
    ap.add_argument("--jobs", type=int, default=2, help="largest local pool")
    args = ap.parse_args()

    from tcawrist.sweep.cases import expand
    from tcawrist.sweep.execute import LocalPool, RayCluster
    from tcawrist.sweep.spec import parse_spec
    from tcawrist.sweep.store import ResultStore
    from tcawrist.sweep.synthetic import SyntheticRunner, synthetic_resolve

    spec = parse_spec(SPEC.format(samples=args.samples))
    t = time.perf_counter()
    study = expand(spec)
    resolve_s = (time.perf_counter() - t) / len(study.cases)
    n = len(study.cases)
    print(f"study: {n} closed-loop cases (PID and NMPC+EKF, 60 s circle + 30 s lead-in)")

    # set-up inside a warm worker: models, controller, plant
    sc = study.cases[1].payload
    sc.build()
    setups = []
    for c in study.cases[:4]:
        t = time.perf_counter()
        c.payload.build()
        setups.append(time.perf_counter() - t)
    setup_s = statistics.median(setups)

    # writing a row: one flush per row (worst case) and per 50 rows
    with tempfile.TemporaryDirectory() as tmp, ResultStore(Path(tmp) / "w.parquet") as store:
        row = {"case_id": "x", **study.cases[0].inputs, "theta_rmse_deg": 1.0, "error": None}
        t = time.perf_counter()
        for i in range(40):
            store.add([{**row, "case_id": str(i)}])
            store.flush()
        row_single_s = (time.perf_counter() - t) / 40
        t = time.perf_counter()
        for k in range(4):
            store.add([{**row, "case_id": f"b{k}-{i}"} for i in range(50)])
            store.flush()
        row_batched_s = (time.perf_counter() - t) / 200

    results = []
    executors = [(f"local pool, {j} worker{'s' * (j > 1)}", lambda j=j: LocalPool(j))
                 for j in range(1, args.jobs + 1)]
    if not args.no_ray:
        executors.append((f"Ray, local cluster ({args.jobs} CPUs)",
                          lambda: RayCluster("local", num_cpus=args.jobs)))
    syn = expand(parse_spec(SPEC.format(samples=200)), synthetic_resolve)
    for label, make in executors:
        with make() as ex:
            cold, walls = _run(study, ex)
            warm, walls = _run(study, ex)
            eng, _ = _run(syn, ex, SyntheticRunner(), batch_target_s=1.0)
            zero, _ = _run(syn, ex, SyntheticRunner(), batch_target_s=0.0)
        mean_case = statistics.fmean(walls)
        busy = warm.elapsed_s * ex.workers
        overhead = max(0.0, busy - sum(walls)) / n
        results.append((label, cold.cases_per_s, warm.cases_per_s, mean_case, overhead,
                        eng.elapsed_s / len(syn.cases), zero.elapsed_s / len(syn.cases)))

    print(f"\n{'executor':34s} {'cold':>8s} {'warm':>8s} {'case s':>8s} {'idle/case':>10s} "
          f"{'engine/case':>12s} {'unbatched':>10s}")
    print(f"{'':34s} {'cases/s':>8s} {'cases/s':>8s} {'(worker)':>8s} {'ms':>10s} "
          f"{'ms':>12s} {'ms':>10s}")
    for label, cps_cold, cps, case_s, ovh, eng, zero in results:
        print(f"{label:34s} {cps_cold:8.2f} {cps:8.2f} {case_s:8.3f} {1e3 * ovh:10.1f} "
              f"{1e3 * eng:12.2f} {1e3 * zero:10.2f}")
    mean_case = statistics.fmean(r[3] for r in results)
    print(f"\nper-case overhead (mean case in a worker: {mean_case:.3f} s):")
    print(f"  resolve + hash in the driver : {1e3 * resolve_s:7.2f} ms")
    print(f"  model/controller/plant set-up: {1e3 * setup_s:7.2f} ms "
          f"({100 * setup_s / mean_case:.1f} % of a case; inside its run)")
    print(f"  writing a row                : {1e3 * row_batched_s:7.2f} ms batched, "
          f"{1e3 * row_single_s:.2f} ms as its own part file")
    best_engine = min(r[5] for r in results)
    total = resolve_s + setup_s + row_batched_s + best_engine
    print(f"  engine (schedule, pickle)    : {1e3 * best_engine:7.2f} ms (batched, best)")
    print(f"  total                        : {1e3 * total:7.2f} ms = "
          f"{100 * total / mean_case:.1f} % of a case")
    print("cold = worker start, imports and the first compilations included; warm = the same "
          "workers again. idle/case = (wall x workers - case time) / cases, warm.")


if __name__ == "__main__":
    main()
