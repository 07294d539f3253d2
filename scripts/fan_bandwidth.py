"""Closed-loop bandwidth and fast tracking with and without fans, beside the audit's bounds.

For the `calibrated` preset with a ``[fan]`` section of gain ``--gain`` (docs/fans.md), on
its digital twin (the twin's fan spread and coupling included), prints:

1. the audit's physical limits of the 15° circle within 3°: passive, fan-limited
   (``analysis/fans.py``, the gain of the section) and instant cooling;
2. the closed-loop bandwidth (``experiments/tracking.py: bandwidth_search``: largest
   top-view error over the second of two cycles at most 3°, 30 s hold first) of the tuned
   PID and the adaptive NMPC with the fans off (their passive runs: bit for bit the runs
   without fans) and of ``pid-tuned-fans`` and ``nmpc-fans``, as a fraction of the bounds,
   and of ``nmpc-fans`` on the nominal plant (its own model: what the twin's mismatch costs);
3. tracking of the reproduction's circle, square and star (`calibrated` sizes) at the
   paper's periods and 2x and 3x faster: top-view RMSE and largest error over the second
   cycle, the hottest true TCA temperature, and the heater and fan energy per cycle.

Usage::

    python scripts/fan_bandwidth.py [--gain 1.5] [--rel-tol 0.02] [--json fans.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from tcawrist.analysis.fans import fan_bound
from tcawrist.experiments.scenario import ControllerKind, Scenario
from tcawrist.experiments.tracking import (
    LEAD_IN_S,
    PERIODS_S,
    SizeFamily,
    bandwidth_search,
    track_options,
)
from tcawrist.params import FanParams, load

CONTROLLERS = (ControllerKind.PID_TUNED, ControllerKind.NMPC_ADAPTIVE,
               ControllerKind.PID_TUNED_FANS, ControllerKind.NMPC_FANS)
SPEEDUPS = (1.0, 2.0, 3.0)


def bounds(p, rel_tol: float) -> dict[str, float]:
    """The audit's limits (Hz) of the 15° circle within 3° (:func:`fan_bound`)."""
    rep = fan_bound(p, target_Hz=None, rel_tol=rel_tol)
    return {"passive_Hz": rep.passive_limit_Hz, "fans_Hz": rep.fan_limit_Hz,
            "instant_cooling_Hz": rep.limit_instant_cooling_Hz}


def tracking(p, kind: ControllerKind, name: str, speedup: float) -> dict[str, float]:
    """One tracking run of two cycles; metrics and energy over the second."""
    period = PERIODS_S[name] / speedup
    sc = Scenario(model=p, controller=kind, trajectory=name,
                  trajectory_options=track_options(SizeFamily.CALIBRATED, name, period),
                  lead_in_s=LEAD_IN_S, cycles=2.0)
    r = sc.run()
    t0 = LEAD_IN_S + period
    m = r.result.metrics_from(t0).to_dict(degrees=True)
    e = r.energy(t0)
    row = r.row()
    return {"period_s": period, "topview_rmse_deg": m["topview_rmse_deg"],
            "topview_me_deg": m["topview_me_deg"],
            "max_true_temperature_C": row["max_true_temperature_C"],
            "t_max_violations": row["t_max_violations"], "guard_clips": row["guard_clips"],
            "heater_J_per_cycle": e["heater_energy_J"],
            "fan_J_per_cycle": e.get("fan_energy_J", 0.0)}


def main() -> None:
    """Measure and print."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain", type=float, default=1.5, help="[fan] max_gain")
    ap.add_argument("--rel-tol", type=float, default=0.02, help="bisection tolerance")
    ap.add_argument("--json", help="write every number to this JSON file")
    ap.add_argument("--no-tracking", action="store_true")
    a = ap.parse_args()
    t_start = time.perf_counter()
    p = load("calibrated").replace(fan=FanParams(max_gain=a.gain))
    out: dict = {"params": f"calibrated + [fan] max_gain = {a.gain:g} (per_tca)",
                 "plant": "its twin (twin effects, fan spread and coupling)"}
    b = bounds(p, a.rel_tol)
    out["bounds"] = b
    print(f"calibrated, [fan] g_max = {a.gain:g}, twin plant; 15 deg circle within 3 deg")
    print(f"audit: passive {b['passive_Hz']:.4f} Hz, fans {b['fans_Hz']:.4f} Hz, "
          f"instant cooling {b['instant_cooling_Hz']:.4f} Hz", flush=True)
    bw = {}
    print("| controller | bandwidth Hz | x passive NMPC | of the passive bound | of the fan "
          "bound | trials |")
    print("|---|---|---|---|---|---|")
    for kind in CONTROLLERS:
        f, trials = bandwidth_search(p, kind, f_lo=0.02, f_hi=0.2, rel_tol=a.rel_tol)
        bw[kind.value] = {"bandwidth_Hz": f, "trials": [list(map(float, t[:2])) + [bool(t[2])]
                                                        for t in trials]}
        ref = bw.get(ControllerKind.NMPC_ADAPTIVE.value, {}).get("bandwidth_Hz")
        print(f"| {kind.value} | {f:.4f} | {f / ref if ref else float('nan'):.2f} | "
              f"{f / b['passive_Hz']:.2f} | {f / b['fans_Hz']:.2f} | {len(trials)} |",
              flush=True)
    # the fan NMPC on the nominal plant (its own model): what the twin's mismatch costs
    f, trials = bandwidth_search(p, ControllerKind.NMPC_FANS, f_lo=0.02, f_hi=0.2,
                                 rel_tol=a.rel_tol, plant=p)
    bw["nmpc-fans-nominal-plant"] = {"bandwidth_Hz": f, "trials": [
        list(map(float, t[:2])) + [bool(t[2])] for t in trials]}
    print(f"| nmpc-fans, nominal plant | {f:.4f} | {f / ref if ref else float('nan'):.2f} | "
          f"{f / b['passive_Hz']:.2f} | {f / b['fans_Hz']:.2f} | {len(trials)} |", flush=True)
    out["bandwidth"] = bw
    if not a.no_tracking:
        rows = []
        print("| trajectory | speed | controller | period s | RMSE deg | ME deg | T max C | "
              "heater J/cycle | fan J/cycle |")
        print("|---|---|---|---|---|---|---|---|---|")
        for name in ("circle", "square", "star"):
            for sp in SPEEDUPS:
                for kind in CONTROLLERS:
                    r = tracking(p, kind, name, sp)
                    r.update({"trajectory": name, "speedup": sp, "controller": kind.value})
                    rows.append(r)
                    print(f"| {name} | {sp:g}x | {kind.value} | {r['period_s']:g} | "
                          f"{r['topview_rmse_deg']:.2f} | {r['topview_me_deg']:.2f} | "
                          f"{r['max_true_temperature_C']:.1f} | {r['heater_J_per_cycle']:.0f} "
                          f"| {r['fan_J_per_cycle']:.1f} |", flush=True)
        out["tracking"] = rows
        viol = sum(r["t_max_violations"] for r in rows)
        print(f"periods above T_max in all tracking runs: {viol}")
    out["wall_s"] = time.perf_counter() - t_start
    print(f"[{out['wall_s']:.0f} s]")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=lambda v: float(np.asarray(v)))


if __name__ == "__main__":
    main()
