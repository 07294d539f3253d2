"""Shared pieces of the experiments: presets, the twin plant, controllers."""

from __future__ import annotations

import dataclasses
import json
from importlib import resources
from typing import Any

from tcawrist import params as tp
from tcawrist.model import WristModel
from tcawrist.params import WristParams
from tcawrist.sim import SimulatedPlant

__all__ = ["twin_of", "make_plant", "make_controller", "EXP_SINE_PEAK_W", "exp_sine_peak"]


def twin_of(p: WristParams) -> WristParams:
    """The digital-twin plant of a parameter set: the same set plus the `twin` effects."""
    return dataclasses.replace(p, name=f"{p.name}+twin", twin=tp.load("twin").twin)


def make_plant(p: WristParams, dt: float = 0.1, method: str = "rk4", seed: int = 0,
               imu: Any = None) -> SimulatedPlant:
    """A simulated plant for parameter set ``p`` (give it :func:`twin_of` for a twin)."""
    return SimulatedPlant(WristModel(p), dt=dt, method=method, imu=imu, seed=seed)


def make_controller(kind: str, p: WristParams, dt: float = 0.1) -> Any:
    """A controller on the model of parameter set ``p``: ``pid``, ``nmpc`` (the paper's:
    open-loop thermal estimate) or ``nmpc-ekf`` (temperatures corrected from the IMU)."""
    model = WristModel(p)
    if kind == "pid":
        from tcawrist.control.pid import PidController

        return PidController(model, dt=dt)
    if kind in ("nmpc", "nmpc-ekf"):
        from tcawrist.control.nmpc import NmpcController
        from tcawrist.control.nmpc_config import EstimatorKind, NmpcConfig

        est = EstimatorKind.EKF if kind == "nmpc-ekf" else EstimatorKind.OPEN_LOOP
        return NmpcController(model, NmpcConfig(estimator=est), dt=dt)
    raise ValueError(f"controller: expected pid, nmpc or nmpc-ekf, got {kind!r}")


#: Peak power (W) of the EXP#1-#4 sines when the fit record is missing.
EXP_SINE_PEAK_W = 3.0


def exp_sine_peak(p: WristParams) -> float:
    """EXP#1-#4 sine peak for a preset: fitted for `calibrated`, else EXP_SINE_PEAK_W."""
    if p.name.startswith("calibrated"):
        try:
            fit = json.loads((resources.files("tcawrist") / "presets" /
                              "calibrated_fit.json").read_text())
            return float(fit["fitted"]["exp_sine_peak_W"])
        except (FileNotFoundError, KeyError, ValueError):
            pass
    return EXP_SINE_PEAK_W
