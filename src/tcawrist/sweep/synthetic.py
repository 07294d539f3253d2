"""A synthetic case: known cost, deterministic metrics, optional failures.

It stands in for the closed loop where the engine itself is measured or tested: executors,
batching, the store and resume (``benchmarks/sweep_speed.py`` uses it for the engine's
own overhead per case). Its metrics are smooth functions of the inputs plus a seeded
pseudo-random term, so that a report shows trends and two runs give identical rows.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["SyntheticRunner", "synthetic_resolve"]


def synthetic_resolve(inputs: Mapping[str, Any], root: Path | None = None) -> dict[str, Any]:
    """Resolver for :func:`~tcawrist.sweep.cases.expand`: the payload is the inputs."""
    return dict(inputs)


@dataclass(frozen=True)
class SyntheticRunner:
    """``runner(inputs) -> metrics`` of known cost.

    Attributes
    ----------
    cost_s
        CPU time spent per case (busy loop, s).
    fail_when
        ``(key, value)`` pairs: a case whose inputs match all of them raises ValueError
        (empty: never).
    crash_when
        ``(key, value)`` pairs: a case whose inputs match all of them kills its worker
        process (``os._exit``), like a segfault would (empty: never).
    """

    cost_s: float = 0.0
    fail_when: tuple[tuple[str, Any], ...] = ()
    crash_when: tuple[tuple[str, Any], ...] = ()

    def __call__(self, payload: Mapping[str, Any]) -> dict[str, Any]:
        """Metrics of one case (degrees, °C, counts)."""
        if self.crash_when and all(payload.get(k) == v for k, v in self.crash_when):
            os._exit(86)
        if self.fail_when and all(payload.get(k) == v for k, v in self.fail_when):
            what = ", ".join(f"{k} = {v!r}" for k, v in self.fail_when)
            raise ValueError(f"synthetic failure for {what}")
        end = time.perf_counter() + self.cost_s
        acc = 0.0
        while time.perf_counter() < end:
            acc += math.sin(acc + 1.0)
        import numpy as np

        from tcawrist.sweep.cases import digest

        rng = np.random.default_rng(int(digest(dict(payload)), 16))
        rel = sum(abs(float(v)) for k, v in payload.items() if k.startswith("rel."))
        load = float(payload.get("load_kg", 0.0))
        wind = float(payload.get("wind_factor", 1.0))
        noise = float(payload.get("imu_noise_deg", 0.0))
        gain = 0.6 if str(payload.get("controller", "")).startswith("nmpc") else 1.0
        base = gain * (0.4 + 3.0 * rel + 4.0 * load + 0.8 * abs(wind - 1.0) + 0.5 * noise)
        theta = base * (1.0 + 0.1 * rng.random())
        return {
            "theta_rmse_deg": theta,
            "theta_me_deg": 2.5 * theta,
            "phi_rmse_deg": 3.0 * base * (1.0 + 0.1 * rng.random()),
            "topview_rmse_deg": 1.2 * theta,
            "topview_me_deg": 3.0 * theta,
            "max_temperature_C": 80.0 + 40.0 * load + 10.0 * rng.random(),
            "tmax_violations": int(rng.integers(0, 3)),
            "solve_time_median_s": self.cost_s / 600.0,
        }
