"""Passive vs fan-limited circle frequency within the tolerance (docs/fans.md).

Prints, for a parameter set, the physical limit of the 15° circle within 3° of top-view
error with passive cooling, with fans of gain ``g_max``, with instant cooling (the heating
ceiling), and the gain that reaches the target frequency. Usage::

    python benchmarks/fan_bound.py [--params calibrated] [--gain 0.7] [--target 0.12]
"""

from __future__ import annotations

import argparse
import json
import math
import time

from tcawrist.analysis.fans import circle_min_error_fans, fan_bound
from tcawrist.model import WristModel
from tcawrist.params import load


def main() -> None:
    """Print the fan bound of one parameter set and a gain sweep."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="calibrated")
    ap.add_argument("--gain", type=float, default=0.7)
    ap.add_argument("--target", type=float, default=0.12)
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    a = ap.parse_args()
    p = load(a.params)
    t0 = time.perf_counter()
    r = fan_bound(p, a.gain, target_Hz=a.target)
    if a.json:
        print(json.dumps(r.as_dict(), indent=2))
        return
    print(f"{p.name}: circle {r.circle_theta_deg:g} deg within {r.tolerance_deg:g} deg")
    print(f"  passive cooling            {r.passive_limit_Hz:.4f} Hz")
    ratio = (f" ({r.fan_limit_Hz / r.passive_limit_Hz:.2f}x)" if r.passive_limit_Hz > 0
             else " (beyond the static reach)" if r.fan_limit_Hz == 0 else "")
    print(f"  fans, g_max = {r.max_gain:<4g}         {r.fan_limit_Hz:.4f} Hz{ratio}")
    print(f"  instant cooling (ceiling)  {r.limit_instant_cooling_Hz:.4f} Hz")
    print(f"  g_max for {r.target_Hz:g} Hz          {r.gain_for_target:.3f}")
    model = WristModel(p)
    th, tol = math.radians(r.circle_theta_deg), math.radians(r.tolerance_deg)
    print(f"  least max error at {r.target_Hz:g} Hz (deg) vs g_max:")
    for g in (0.0, 0.35, 0.7, 1.0, 1.5, 3.0, math.inf):
        e = math.degrees(circle_min_error_fans(model, th, r.target_Hz, g))
        print(f"    g_max = {g:<5g} {e:6.3f}" + ("  (within)" if e <= math.degrees(tol) else ""))
    print(f"  [{time.perf_counter() - t0:.1f} s]")


if __name__ == "__main__":
    main()
