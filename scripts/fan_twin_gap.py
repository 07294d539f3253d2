"""Where the fan NMPC's bandwidth goes on the `calibrated` twin (docs/fans.md, section 8).

`calibrated` with ``[fan] max_gain = --gain``; the 15° circle, two cycles after the 30 s
hold, largest top-view error over the second cycle (the bandwidth criterion: ≤ 3°). Prints:

1. **what the twin's physics costs with a perfect model**: ``nmpc-fans`` whose model *is*
   the plant (each plant's own parameters given to the controller), on the nominal plant, on
   the nominal plant with the twin's airflow coupling, on the twin's per-TCA spread with
   nominal fans, on the twin's spread and fans without friction and convection growth
   (``kappa``), and the default (nominal model on the full twin);
2. **the audit's least achievable maximum error** (the LP, ``analysis/fans.py``) at the same
   frequencies, on the nominal set and with the twin's per-TCA constants and fan spread
   (every fan's gain at its full-flow value: a relaxation, so still a bound);
3. **the guard and the horizon**: the default run beside runs whose loop guard and the
   controller's copy of it take the conductance scale ``--relax``
   (``FanGuard.set_time_scale(1 / relax)``, as a learned bound of the plant's time constant
   would set it: ``FanNmpcController.set_guard_time_scale``; the controller plans inside the
   same relaxed guard), with 10 one-stage moves (before the growing moves) and 30 moves
   instead of the default 8 growing ones, and the perfect-model runs of 1. with 30 moves and
   with an exact guard (credit 1, the model's own spin-up lag); with the largest true TCA
   temperature and guard estimate;
4. **the NMPC's settings with a perfect model** at the last frequency: guard, SQP
   iterations, weights, horizon, moves, grid (docs/fans.md, "The twin's own limit").

Usage::

    python scripts/fan_twin_gap.py [--gain 1.5] [--freqs 0.105,0.11,0.12] [--relax 1.15]
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from tcawrist.analysis.fans import circle_min_error_fans
from tcawrist.control.fan_guard import FanGuard
from tcawrist.control.fan_nmpc import FanNmpcController, growing_move_blocks
from tcawrist.control.loop import run_closed_loop
from tcawrist.experiments.scenario import ControllerKind, Scenario, twin_of
from tcawrist.experiments.tracking import LEAD_IN_S
from tcawrist.model.wrist import WristModel
from tcawrist.params import TWIN_FAN_GAIN_SCALE, FanParams, load


def scenario(model, plant, f: float) -> Scenario:
    """The bandwidth circle of ``f`` Hz."""
    return Scenario(model=model, plant=plant, controller=ControllerKind.NMPC_FANS,
                    trajectory="bandwidth", lead_in_s=LEAD_IN_S,
                    trajectory_options=(("theta_deg", 15.0), ("frequency_hz", f),
                                        ("cycles", 2.0)))


def closed_loop(model, plant, f: float, control_steps: int | None = None,
                relax: float | None = None, exact_guard: bool = False,
                **config: object) -> tuple[float, float, float, float]:
    """One run of ``nmpc-fans`` (``plant`` None: the twin of ``model``; ``config``: fields
    of its ``FanNmpcConfig``): largest and RMS top-view error (°) over the second cycle,
    hottest true TCA and guard estimate (°C)."""
    sc = scenario(model, plant, f)
    ctrl, plant_, ref, x0 = sc.build()
    kw = {"credit": 1.0, "spin_up_factor": 1.0} if exact_guard else {}
    if control_steps is not None or exact_guard or config:
        cfg = dataclasses.replace(ctrl.config, **({} if control_steps is None else {
            "control_steps": control_steps,
            "move_blocks": config.pop("move_blocks", (1,) * control_steps)}),
                                  **({"guard_credit": 1.0, "guard_spin_up_factor": 1.0}
                                     if exact_guard else {}), **config)
        ctrl = FanNmpcController(ctrl.model, cfg, dt=sc.dt_s)
    guard = FanGuard.for_model_error(sc.model_params(), sc.dt_s, 0.0, **kw)
    if relax is not None:  # the loop hands it to its guard (guard_time_scale)
        ctrl.set_guard_time_scale(1.0 / relax)
    res = run_closed_loop(ctrl, plant_, ref, sc.run_duration_s, x0=x0, guard=guard)
    m = res.metrics_from(LEAD_IN_S + 1.0 / f)
    x = np.asarray(res.x)
    return (math.degrees(m.topview_me), math.degrees(m.topview_rmse),
            float(np.max(x[:, 4:7])), float(np.max(res.temperature_estimate)))


def line(f: float, name: str, r: tuple[float, float, float, float]) -> None:
    """One printed row."""
    print(f"  {f:.3f} Hz  {name:48s} {r[0]:5.2f} {r[1]:5.2f}  {r[2]:5.1f} / {r[3]:5.1f}",
          flush=True)


def main() -> None:
    """Measure and print."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain", type=float, default=1.5, help="[fan] max_gain")
    ap.add_argument("--freqs", default="0.105,0.11,0.12", help="circle frequencies (Hz)")
    ap.add_argument("--relax", type=float, default=1.15,
                    help="guard conductance scale of the what-if runs (> 1)")
    a = ap.parse_args()
    freqs = [float(v) for v in a.freqs.split(",")]
    p = load("calibrated").replace(fan=FanParams(max_gain=a.gain))
    tw = twin_of(p)
    still = dataclasses.replace(tw.twin, joint_friction_N_m=0.0, convection_per_K=0.0)
    spread = dataclasses.replace(p, name="twin spread", twin=still)
    coupled_fan = dataclasses.replace(p.fan, neighbour_fraction=tw.fan.neighbour_fraction)
    perfect = {
        "nominal": p,
        "nominal + the twin's coupling": dataclasses.replace(p, fan=coupled_fan),
        "the twin's per-TCA spread, nominal fans": spread,
        "the twin without friction and kappa": dataclasses.replace(spread, fan=tw.fan),
    }
    print(f"calibrated, [fan] g_max = {a.gain:g}; 15 deg circle, largest error over the "
          f"second cycle (deg), RMSE, hottest true TCA / guard estimate (C)")
    print("1. perfect model (the controller's model is the plant)")
    for f in freqs:
        for name, q in perfect.items():
            line(f, name, closed_loop(q, q, f))
        line(f, "default: nominal model on the twin", closed_loop(p, None, f))
    print("2. audit LP: least achievable largest error (deg)")
    g_twin = a.gain * np.asarray(TWIN_FAN_GAIN_SCALE)
    for f in freqs:
        lo = math.degrees(circle_min_error_fans(WristModel(p), math.radians(15.0), f, a.gain))
        lt = math.degrees(circle_min_error_fans(WristModel(spread), math.radians(15.0), f,
                                                g_twin))
        print(f"  {f:.3f} Hz  nominal {lo:.2f}   twin spread and fan gains {lt:.2f}")
    print(f"3. the guard relaxed to a conductance scale of {a.relax:g}; 30 moves")
    twin_still = perfect["the twin without friction and kappa"]
    for f in freqs:
        line(f, "the twin, 10 one-stage moves", closed_loop(p, None, f, 10))
        line(f, "the twin, relaxed guard", closed_loop(p, None, f, relax=a.relax))
        line(f, "the twin, 30 moves", closed_loop(p, None, f, 30))
        line(f, "the twin, relaxed guard, 30 moves", closed_loop(p, None, f, 30, a.relax))
        line(f, "perfect model: nominal, 30 moves", closed_loop(p, p, f, 30))
        cpl = perfect["nominal + the twin's coupling"]
        line(f, "perfect model: nominal + coupling, 30 moves", closed_loop(cpl, cpl, f, 30))
        line(f, "perfect model: twin w/o friction, kappa, 30 moves",
             closed_loop(twin_still, twin_still, f, 30))
        line(f, "  the same with an exact guard", closed_loop(twin_still, twin_still, f, 30,
                                                           exact_guard=True))
    f = freqs[-1]
    print(f"4. the perfect-model twin (without friction and kappa) at {f:g} Hz: the NMPC's "
          f"settings (scripts/fan_twin_optimum.py --plants still: its optimum)")
    small = {"s_weight": (0.0,) * 3, "r_weight": (0.1,) * 3, "fan_weight": 0.1,
             "fan_rate_weight": 0.1}
    for name, kw in (("default", {}), ("exact guard", {"exact_guard": True}),
                     ("3 SQP iterations a step", {"sqp_iterations": 3}),
                     ("S = 0, R = 0.1", {"s_weight": (0.0,) * 3, "r_weight": (0.1,) * 3}),
                     ("S_f = R_f = 0.1", {"fan_weight": 0.1, "fan_rate_weight": 0.1}),
                     ("Q = 100", {"q_weight": (100.0, 100.0)}),
                     ("45 stages (18.5 s)", {"prediction_steps": 45,
                                             "move_blocks": growing_move_blocks(45, 8)}),
                     ("12 moves", {"control_steps": 12,
                                   "move_blocks": growing_move_blocks(30, 12)}),
                     ("0.3 s grid, 40 stages", {"step_s": 0.3, "prediction_steps": 40,
                                                "move_blocks": growing_move_blocks(40, 8)}),
                     ("its temperature limit 140 C (T_max 150 C)",
                      {"max_temperature_C": 140.0}),
                     ("exact guard, 3 iterations, small weights",
                      {"exact_guard": True, "sqp_iterations": 3, **small})):
        line(f, name, closed_loop(twin_still, twin_still, f, **kw))


if __name__ == "__main__":
    main()
