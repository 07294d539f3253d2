"""Per-step time of the NMPC with fans beside the wrist NMPC, in one run (docs/fans.md).

Runs closed loops of the 15° circle on the `calibrated` twin with fans (``[fan]``
``max_gain`` = ``--gain``), one per controller, and prints median / p95 / p99 / max of the
controller's time per step (``StepRecord.solve_time_s``: the whole call, estimator and
Python included) and the ratio of medians to the wrist NMPC (``nmpc-adaptive``, the
passive controller: its fans stay off). Controllers:

* ``nmpc-adaptive``: the wrist NMPC (heaters only, 1 s grid, p = 30, N = 10);
* ``nmpc-fans``: heaters and three fans (0.41 s grid, p = 30, N = 10: a QP of 60
  variables with 90 linearised guard rows, rebuilt every step);
* ``nmpc-fans (shared)``: one shared fan (QP of 40 variables);
* ``nmpc-fans (numpy reference)``: ``nmpc-fans`` with ``compiled=False``: the QP built in
  numpy around the two bilinear chains (``FanNmpcController._qp``, ``fan_nmpc._Chain``) and
  the estimator's numpy update, instead of the one compiled call per step
  (``fan_ocp.fan_step_function``) and the compiled estimator update (the default): the
  same plans (tested), side by side, with the ratio of medians to ``nmpc-fans``.

``--profile`` adds where the time of the fan NMPC's step goes (per-step medians of the
estimator, building the QP (the one call and the Hessian product), the QP solve and the
rest).

Usage::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 taskset -c 1 python benchmarks/fan_nmpc_speed.py \
        --profile
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tcawrist import params
from tcawrist.experiments.scenario import Scenario
from tcawrist.params import FanParams, FanPlacement


def scenario(kind: str, gain: float, freq: float, shared: bool = False) -> Scenario:
    """The bandwidth circle (15°, two cycles, 30 s lead-in) on the twin with fans."""
    fan = FanParams(max_gain=gain, placement=FanPlacement.SHARED if shared
                    else FanPlacement.PER_TCA)
    p = params.load("calibrated").replace(fan=fan)
    return Scenario(model=p, controller=kind, trajectory="bandwidth",
                    trajectory_options=(("theta_deg", 15.0), ("frequency_hz", freq),
                                        ("cycles", 2.0)), lead_in_s=30.0)


def stats(times_s: np.ndarray) -> dict[str, float]:
    """Median, p95, p99 and max in ms."""
    ms = 1e3 * np.asarray(times_s)
    return {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)),
            "p99": float(np.percentile(ms, 99)), "max": float(np.max(ms))}


def reference_run(sc: Scenario):  # noqa: ANN201
    """The closed loop of ``sc`` with the fan NMPC's numpy reference (``compiled=False``)."""
    from tcawrist.control.fan_nmpc import FanNmpcController
    from tcawrist.control.loop import run_closed_loop

    ctrl, plant, ref, x0 = sc.build()
    ctrl = FanNmpcController(ctrl.model, ctrl.config, ctrl.dt, compiled=False)
    return run_closed_loop(ctrl, plant, ref, sc.run_duration_s, x0=x0)


def profile(sc: Scenario) -> dict[str, float]:
    """Per-step medians (µs) of the fan NMPC's parts, by timers around each call."""
    from tcawrist.control.loop import run_closed_loop

    ctrl, plant, ref, x0 = sc.build()
    spans: dict[str, list[float]] = {"estimator": [], "build QP": [], "QP solve": []}

    def timed(obj: object, name: str, key: str) -> None:
        f = getattr(obj, name)

        def wrapper(*a, **k):  # noqa: ANN002, ANN003
            t0 = time.perf_counter()
            out = f(*a, **k)
            spans[key].append(time.perf_counter() - t0)
            return out

        setattr(obj, name, wrapper)

    timed(ctrl.estimator, "update", "estimator")
    timed(ctrl, "_step_qp", "build QP")
    timed(ctrl.qp, "solve", "QP solve")
    res = run_closed_loop(ctrl, plant, ref, sc.run_duration_s, x0=x0)
    total = res.solve_time_s[:-1]
    out = {k: float(np.median(v) * 1e6) for k, v in spans.items()}
    out["step"] = float(np.median(total) * 1e6)
    out["rest"] = out["step"] - sum(out[k] for k in spans)
    return out


def main() -> None:
    """Run the loops and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain", type=float, default=1.5, help="[fan] max_gain")
    ap.add_argument("--freq", type=float, default=0.1, help="circle frequency (Hz)")
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args()
    rows = []
    for name, kind, shared in (("nmpc-adaptive (wrist NMPC)", "nmpc-adaptive", False),
                               ("nmpc-fans", "nmpc-fans", False),
                               ("nmpc-fans (shared fan)", "nmpc-fans", True)):
        sc = scenario(kind, a.gain, a.freq, shared)
        sc.run()  # warm-up: compiled libraries loaded, caches filled
        r = sc.run()
        res = r.result
        s = stats(res.solve_time_s[:-1])
        err = np.degrees(res.metrics_from(30.0 + 1 / a.freq).topview_me)
        rows.append((name, len(res.t) - 1, s, err))
    sc = scenario("nmpc-fans", a.gain, a.freq)
    reference_run(sc)  # warm-up
    res = reference_run(sc)
    rows.append(("nmpc-fans (numpy reference)", len(res.t) - 1, stats(res.solve_time_s[:-1]),
                 np.degrees(res.metrics_from(30.0 + 1 / a.freq).topview_me)))
    base = rows[0][2]["median"]
    print(f"calibrated twin with fans (g_max = {a.gain:g}), 15 deg circle at {a.freq:g} Hz")
    print("| controller | steps | median ms | p95 ms | p99 ms | max ms | median ratio (x wrist "
          "NMPC) | max top-view error deg |")
    print("|---|---|---|---|---|---|---|---|")
    for name, n, s, err in rows:
        print(f"| {name} | {n} | {s['median']:.3f} | {s['p95']:.3f} | {s['p99']:.3f} | "
              f"{s['max']:.3f} | {s['median'] / base:.2f} | {err:.2f} |")
    print(f"numpy reference / one call (nmpc-fans), median: "
          f"{rows[3][2]['median'] / rows[1][2]['median']:.2f}, p99: "
          f"{rows[3][2]['p99'] / rows[1][2]['p99']:.2f}")
    print("targets (the wrist NMPC's): median <= 0.15 ms, p99 <= 1 ms")
    if a.profile:
        prof = profile(scenario("nmpc-fans", a.gain, a.freq))
        print("fan NMPC step, per-step medians (us): " + ", ".join(
            f"{k} {v:.1f}" for k, v in prof.items()))


if __name__ == "__main__":
    main()
