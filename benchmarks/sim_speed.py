"""Benchmark: wall time of 600 s of simulated time, side by side.

Compares the adaptive integrator (CVODES, restarted every period) and fixed-step RK4
(20 substeps per 0.1 s), each with the model compiled to C and interpreted by CasADi's
virtual machine, on EXP#4's input (three TCAs, 1/120 Hz sines 120° apart). Prints the
median of ``--repeat`` runs and the ratios. Run: ``python benchmarks/sim_speed.py``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

CHILD = r"""
import sys, time, numpy as np
from tcawrist import params
from tcawrist.model import WristModel
from tcawrist.sim import simulate
from tcawrist.sim.inputs import OpenLoopInput
m = WristModel(params.load("paper"))
drive = OpenLoopInput("sine", (1, 2, 3), 3.0, 1 / 120)
simulate(m, drive, 1.0, method=sys.argv[1])  # warm-up (builds the integrator)
times = []
for _ in range(int(sys.argv[2])):
    t = time.perf_counter()
    res = simulate(m, drive, 600.0, method=sys.argv[1])
    times.append(time.perf_counter() - t)
print(min(times), np.median(times), np.degrees(res.theta[-1]))
"""


def run(method: str, compiled: bool, repeat: int) -> tuple[float, float, float]:
    env = {"TCAWRIST_COMPILE": "1" if compiled else "0"}
    import os

    out = subprocess.run([sys.executable, "-c", CHILD, method, str(repeat)], check=True,
                         capture_output=True, text=True, env={**os.environ, **env}).stdout
    best, med, theta = (float(v) for v in out.split())
    return best, med, theta


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rows = []
    t0 = time.perf_counter()
    for method in ("adaptive", "rk4"):
        for compiled in (True, False):
            best, med, theta = run(method, compiled, args.repeat)
            rows.append((method, "C (gcc)" if compiled else "CasADi VM", best, med, theta))
    ref = rows[0][3]
    print(f"600 s of simulated time, EXP#4 input, median of {args.repeat} runs")
    print(f"{'integrator':<10} {'evaluation':<10} {'median s':>9} {'best s':>8} "
          f"{'x real time':>11} {'vs adaptive C':>14} {'theta end':>10}")
    for method, ev, best, med, theta in rows:
        print(f"{method:<10} {ev:<10} {med:9.3f} {best:8.3f} {600 / med:11.0f} "
              f"{med / ref:14.2f} {theta:9.5f}°")
    print(f"(benchmark wall time {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
