"""Benchmark: seconds per closed-loop case inside a worker, before and after, side by side.

The case is issue 11's unit of a sweep: a 60 s circle (20°, no lead-in) on the twin of
`calibrated`, RK4 with 20 substeps at dt = 0.1 s, run by ``Scenario.run()`` for
``nmpc-ekf``, ``nmpc-paper`` and ``pid-paper``. *Before* is the working tree with the
loop's files (model/wrist.py, sim/integrators.py, sim/plant.py, sim/sensors.py,
control/loop.py, control/safety.py) taken from ``--baseline`` (a git revision); *after*
is the working tree. Each variant runs in its own worker process (imports and compiled
libraries loaded, one warm-up case, then ``--repeat`` cases); the two alternate over
``--rounds`` rounds so that machine load hits both alike; medians are printed.

Printed:

* seconds per case: ``Scenario.run()`` wall time (set-up + loop; median and best), the loop alone
  (``run_closed_loop``), the per-case set-up (models, controller, plant, rest state) and
  its share, the real-time factor (60 s / loop), and the ratio before/after;
* the plant and the loop alone per period: the same run with a controller that costs
  nothing (a constant request);
* a breakdown per period (µs, exclusive times of an instrumented run): the plant's
  integration, its polar state, the IMU model, the rest of ``apply``/``advance``, the
  guard, reference sampling, the controller (with its ``applied`` hook) and the loop's own
  Python (what is left of the loop's time).

Run (pin one core, one BLAS thread)::

    taskset -c 1 env OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/loop_speed.py

``--quick`` for one round of two repeats; ``--controllers pid-paper`` for a subset.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The files whose speed this benchmark is about (``before`` takes them from the baseline).
LOOP_FILES = ("model/wrist.py", "sim/integrators.py", "sim/plant.py", "sim/sensors.py",
              "control/loop.py", "control/safety.py")
#: The last revision before the one-call-per-period plant.
DEFAULT_BASELINE = "1d5e5be"
CONTROLLERS = ("nmpc-ekf", "nmpc-paper", "pid-paper")

WORKER = r'''
import json, sys, time
from tcawrist import params
from tcawrist.experiments.scenario import Scenario
import tcawrist.control.loop as loop_mod

controllers, repeat, instrument = sys.argv[1].split(","), int(sys.argv[2]), sys.argv[3] == "1"
base = params.load("calibrated")

def case(kind):
    return Scenario(model=base, controller=kind, trajectory="circle",
                    trajectory_options=(("radius_deg", 20.0), ("period_s", 60.0)),
                    lead_in_s=0.0)

loop_time = [0.0]
_run = loop_mod.run_closed_loop
def timed_loop(*a, **k):
    t = time.perf_counter()
    try:
        return _run(*a, **k)
    finally:
        loop_time[0] = time.perf_counter() - t
loop_mod.run_closed_loop = timed_loop

out = {}
for kind in controllers:
    sc = case(kind)
    t = time.perf_counter()
    sc.run()  # warm-up: a worker that has run a case before
    first = time.perf_counter() - t
    wall, loop = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        sc.run()
        wall.append(time.perf_counter() - t)
        loop.append(loop_time[0])
    out[kind] = {"wall": wall, "loop": loop, "first": first}

# the plant and the loop alone: a controller that costs nothing (a constant request)
import numpy as np
from tcawrist.control.base import StepRecord

class Constant:
    dt = 0.1
    def __init__(self):
        self.rec = StepRecord(u=np.array([2.0, 1.0, 0.5]))
    def reset(self):
        pass
    def __call__(self, t, measurement, reference):
        return self.rec

sc = case("pid-paper")
_, plant, ref, x0 = sc.build()
null = []
for _ in range(repeat + 1):
    t = time.perf_counter()
    res = _run(Constant(), plant, ref, sc.run_duration_s, x0=x0)
    null.append((time.perf_counter() - t) / (len(res.t) - 1))
out["constant"] = {"per_period": null[1:]}

if instrument:
    # exclusive times: each wrapper charges its callees' time to them, not to itself
    from tcawrist.control.safety import ThermalGuard
    from tcawrist.experiments import scenario as scen
    from tcawrist.model.wrist import WristModel
    from tcawrist.sim import integrators, sensors
    from tcawrist.sim.plant import SimulatedPlant
    acc, stack = {}, []
    def wrap(label, fn):
        def w(*a, **k):
            stack.append(0.0)
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                d = time.perf_counter() - t
                inner = stack.pop()
                acc[label] = acc.get(label, 0.0) + d - inner
                if stack:
                    stack[-1] += d
        return w
    def patch(owner, name, label):
        attr = owner.__dict__[name]
        if isinstance(attr, property):
            setattr(owner, name, property(wrap(label, attr.fget)))
        else:
            setattr(owner, name, wrap(label, attr))
    patch(SimulatedPlant, "advance", "plant: apply/advance rest")
    patch(SimulatedPlant, "apply", "plant: apply/advance rest")
    patch(SimulatedPlant, "state", "plant: polar state")
    patch(WristModel, "to_polar", "plant: polar state")
    patch(integrators.IntervalIntegrator, "step", "plant: integration")
    if hasattr(integrators, "PeriodStepper"):
        patch(integrators.PeriodStepper, "advance", "plant: integration")
        patch(integrators, "_polar_of_tilt", "plant: polar state")
    patch(sensors.ImuSensor, "measure", "IMU model")
    for name in ("filter", "advance"):
        patch(ThermalGuard, name, "guard")
    patch(scen.LeadIn, "at", "reference sampling")
    for kind in controllers:
        sc = case(kind)
        ctrl, plant, ref, x0 = sc.build()
        for name in ("__call__", "applied"):
            if name in type(ctrl).__dict__:
                patch(type(ctrl), name, "controller")
        acc.clear()
        t = time.perf_counter()
        res = _run(ctrl, plant, ref, sc.run_duration_s, x0=x0)
        total = time.perf_counter() - t
        periods = len(res.t) - 1
        per = {k: v / periods * 1e6 for k, v in acc.items()}
        per["loop's own Python"] = (total - sum(acc.values())) / periods * 1e6
        per["total"] = total / periods * 1e6
        out[kind]["breakdown_us"] = per
print(json.dumps(out))
'''

ROWS = ("plant: integration", "plant: polar state", "IMU model", "plant: apply/advance rest",
        "guard", "reference sampling", "controller", "loop's own Python", "total")


def baseline_tree(rev: str, dest: Path) -> Path:
    """The working tree's ``src`` with :data:`LOOP_FILES` as they were at ``rev``."""
    src = dest / "src"
    shutil.copytree(ROOT / "src", src, ignore=shutil.ignore_patterns("__pycache__"))
    for rel in LOOP_FILES:
        text = subprocess.run(["git", "show", f"{rev}:src/tcawrist/{rel}"], cwd=ROOT,
                              check=True, capture_output=True, text=True).stdout
        (src / "tcawrist" / rel).write_text(text)
    return src


def worker(src: Path, controllers: list[str], repeat: int, instrument: bool) -> dict:
    """Run the worker script with ``src`` first on the path; its JSON output."""
    env = {**os.environ, "PYTHONPATH": str(src), "OPENBLAS_NUM_THREADS": "1",
           "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", WORKER, ",".join(controllers), str(repeat),
                          "1" if instrument else "0"], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default=DEFAULT_BASELINE,
                    help="git revision of the loop's files for 'before' (default: %(default)s)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3, help="cases per worker and round")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--quick", action="store_true", help="one round of two repeats")
    args = ap.parse_args()
    if args.quick:
        args.rounds, args.repeat = 1, 2
    ctrls = args.controllers.split(",")
    t0 = time.perf_counter()
    samples: dict[str, dict[str, dict[str, list[float]]]] = {"before": {}, "after": {}}
    breakdown: dict[str, dict] = {"before": {}, "after": {}}
    per_period: dict[str, list[float]] = {"before": [], "after": []}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"before": baseline_tree(args.baseline, Path(tmp)), "after": ROOT / "src"}
        for r in range(args.rounds):
            for variant, src in trees.items():
                res = worker(src, ctrls, args.repeat, instrument=(r == args.rounds - 1))
                per_period[variant] += res.pop("constant")["per_period"]
                for kind, d in res.items():
                    s = samples[variant].setdefault(kind, {"wall": [], "loop": [],
                                                           "first": []})
                    s["first"].append(d["first"])
                    s["wall"] += d["wall"]
                    s["loop"] += d["loop"]
                    if "breakdown_us" in d:
                        breakdown[variant][kind] = d["breakdown_us"]
    med = statistics.median
    n = args.rounds * args.repeat
    print(f"60 s circle (20°), twin of 'calibrated', RK4 x20 at 0.1 s, inside a warm worker; "
          f"median of {n} cases; before = loop files at {args.baseline}")
    print(f"{'controller':<11} {'':<7} {'case s':>7} {'best s':>7} {'loop s':>7} "
          f"{'set-up s':>8} {'set-up %':>8} {'x real time':>11} {'before/after':>12} "
          f"{'1st case s':>10}")
    for kind in ctrls:
        ref_wall = med(samples["before"][kind]["wall"])
        for variant in ("before", "after"):
            s = samples[variant][kind]
            wall, loop = med(s["wall"]), med(s["loop"])
            setup = med([w - lp for w, lp in zip(s["wall"], s["loop"], strict=True)])
            ratio = f"{ref_wall / wall:12.2f}" if variant == "after" else f"{'':12}"
            print(f"{kind:<11} {variant:<7} {wall:7.3f} {min(s['wall']):7.3f} {loop:7.3f} "
                  f"{setup:8.4f} {100 * setup / wall:7.1f}% {60.0 / loop:11.0f} {ratio} "
                  f"{med(s['first']):10.3f}")
    print("(1st case: the first case of its kind in a worker process, after the imports: "
          "controller set-up and first calls)")
    pb, pa = (1e6 * med(per_period[v]) for v in ("before", "after"))
    bb, ba = (1e6 * min(per_period[v]) for v in ("before", "after"))
    print(f"\nplant + loop per period, constant-power controller (no instrumentation): "
          f"before {pb:.1f} µs (best {bb:.1f}), after {pa:.1f} µs (best {ba:.1f}), "
          f"ratio {pb / pa:.2f}")
    print("\nper period (µs, exclusive, one instrumented case each; wrappers add ~0.5 µs "
          "per call)")
    head = "".join(f" {k[:10]:>10} {'':>6}" for k in ctrls)
    print(f"{'':<26}" + head)
    print(f"{'':<26}" + "".join(f" {'before':>8} {'after':>8}" for _ in ctrls))
    for row in ROWS:
        cells = "".join(f" {breakdown['before'][k].get(row, 0.0):8.1f} "
                        f"{breakdown['after'][k].get(row, 0.0):8.1f}" for k in ctrls)
        print(f"{row:<26}" + cells)
    plant_rows = ROWS[:5] + ("reference sampling", "loop's own Python")
    cells = "".join(f" {sum(breakdown['before'][k].get(r, 0.0) for r in plant_rows):8.1f} "
                    f"{sum(breakdown['after'][k].get(r, 0.0) for r in plant_rows):8.1f}"
                    for k in ctrls)
    print(f"{'plant + loop (no ctrl)':<26}" + cells)
    print(f"(benchmark wall time {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
