"""Speed of the whole-arm NMPC per control step (N = 3), Python included, and its static map.

Run on one core with single-threaded BLAS (the target: median <= 2 ms, p99 <= 10 ms)::

    taskset -c 1 env OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 \\
        python benchmarks/arm_nmpc_speed.py            # ~1 min
    python benchmarks/arm_nmpc_speed.py --seconds 60   # a shorter closed loop

Prints:

* the closed loop on the paper's square (200 s, ``arm3`` against its twin, EKF): the time of
  each controller call as the loop measures it (``call_time_s``: estimator, output
  disturbance, reference outputs, QP build, DAQP, Python), median / p90 / p99 / max;
* a per-component profile of one step (static map over the horizon, EKF update, QP build,
  DAQP solve);
* the static map's accuracy from warm guesses: the equilibrium after the map's two Newton
  iterations from the last prediction, against the polished one, along the same run; and
  from a cold (straight) guess.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=200.0, help="closed-loop length after "
                    "the 20 s lead-in (s)")
    ap.add_argument("--trajectory", default="square")
    args = ap.parse_args()

    from tcawrist.arm_params import load_arm
    from tcawrist.control.arm_nmpc import ArmNmpc
    from tcawrist.control.arm_references import make_arm_reference
    from tcawrist.control.arm_safety import ArmThermalGuard
    from tcawrist.control.loop import run_closed_loop
    from tcawrist.experiments.arm import arm_twin
    from tcawrist.model.arm import ArmModel
    from tcawrist.model.arm_statics import arm_static_map
    from tcawrist.sim.arm_plant import ArmPlant

    print(f"BLAS threads: OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '?')}, "
          f"cpu affinity {sorted(os.sched_getaffinity(0))}")
    arm = load_arm("arm3")
    model, pmodel = ArmModel(arm), ArmModel(arm_twin(arm))
    ref = make_arm_reference(args.trajectory, arm, lead_in_s=20.0)
    ctl = ArmNmpc(model)
    plant = ArmPlant(pmodel)
    duration = min(ref.duration, 20.0 + args.seconds)
    t0 = time.perf_counter()
    res = run_closed_loop(ctl, plant, ref, duration, guard=ArmThermalGuard(arm, 0.1),
                          x0=plant.settled_state())
    wall = time.perf_counter() - t0
    call = res.call_time_s[:-1] * 1e3
    q = np.percentile(call, [50, 90, 99])
    print(f"\nclosed loop: {args.trajectory}, {duration:g} s ({call.size} steps), wall "
          f"{wall:.1f} s, fallbacks {res.fallbacks}")
    print(f"  NMPC call (ms): median {q[0]:.2f}  p90 {q[1]:.2f}  p99 {q[2]:.2f}  "
          f"max {call.max():.2f}   (first call {call[0]:.2f}: cold static map)")
    print(f"  target: median <= 2 ms, p99 <= 10 ms -> "
          f"{'met' if q[0] <= 2 and q[2] <= 10 else 'NOT met'}")

    # per-component profile at a mid-run state
    ocp = ctl.ocp
    T0 = np.asarray(res.temperature_estimate[len(call) // 2])
    U = np.tile(np.asarray(res.u[len(call) // 2]), (ocp.N, 1))
    yref = np.zeros((ocp.p, ocp.ny))
    Tst = ocp.temperatures(T0, U)

    def timeit(f, n: int = 300) -> float:  # noqa: ANN001
        f()
        t = time.perf_counter()
        for _ in range(n):
            f()
        return (time.perf_counter() - t) / n * 1e3

    H, g, ub, *_ = ocp.qp(T0, U, yref, U[0], np.zeros(ocp.ny))
    print("\none step, by component (ms):")
    print(f"  static map, {ocp.p} stages (2 Newton + IFT): {timeit(lambda: ocp.static(Tst)):.3f}")
    print(f"  QP build incl. static map:               "
          f"{timeit(lambda: ocp.qp(T0, U, yref, U[0], np.zeros(ocp.ny))):.3f}")
    print(f"  DAQP solve ({H.shape[0]} moves, {ub.size} T rows):       "
          f"{timeit(lambda: ctl.qp.solve(H, g, None, ub, None, None, U.ravel())):.3f}")
    meas = res.measurement[len(call) // 2]
    est = ctl.estimator
    print(f"  EKF update (1 static map + 9x9 algebra):  "
          f"{timeit(lambda: est.update(None, meas)):.3f}")

    # accuracy of the unrolled Newton from the guesses the controller uses
    f1 = arm_static_map(3, 1)
    errs, cold = [], []
    for k in range(0, len(call), max(1, len(call) // 200)):
        T = res.temperature_estimate[k]
        q_exact = model.static_equilibrium(T, q0=model.static_equilibrium(T))
        guess = model.static_equilibrium(res.temperature_estimate[max(k - 10, 0)])
        qk = np.asarray(f1(T, guess, model.p)[0]).ravel()  # 1 s old guess
        qc = np.asarray(f1(T, np.zeros(6), model.p)[0]).ravel()
        errs.append(np.abs(qk - q_exact).max())
        cold.append(np.abs(qc - q_exact).max())
    print("\nstatic map accuracy (tilt, max abs; 1e-6 is 1e-4 deg):")
    print(f"  from the equilibrium 1 s earlier: median {np.median(errs):.1e}, max "
          f"{np.max(errs):.1e}")
    print(f"  from the straight arm (cold):     median {np.median(cold):.1e}, max "
          f"{np.max(cold):.1e}")


if __name__ == "__main__":
    main()
