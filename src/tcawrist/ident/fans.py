"""Identification of the fan gain from a log of fan steps (docs/fans.md).

The rest of the thermal model (``lambda_0``, ``C_th``, ``T_amb`` per channel, the fan's
spin-up time constant and placement) is taken as known, from the still-air identification
(:mod:`tcawrist.ident.fit`) and a tachometer or data sheet. The log holds the measured TCA
temperatures under held heater powers and fan duties; this slice fits the fan gain
``g_max`` (and optionally the exponent ``m``) by output error: the fan-aware open-loop
simulation (:func:`tcawrist.model.fan.simulate_thermal`) from fitted initial temperatures,
compared with every logged temperature. Output error is unbiased under white measurement
noise, where an equation-error (one-step) fit would not be.

The interval is the linearised one, ``theta +- z sqrt(diag(s^2 (J^T J)^-1))`` with
``s^2`` the residual variance: valid for small, white, Gaussian measurement noise.
Identifying from the pose through the static map (no thermometer on the rig) is left for
the full identification (:mod:`tcawrist.ident`), where fans become model inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import norm

from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep

__all__ = ["FanGainFit", "fan_step_inputs", "fit_fan_gain"]


@dataclass(frozen=True)
class FanGainFit:
    """Fitted fan parameters with their intervals.

    Attributes
    ----------
    max_gain : float
        ``g_max`` (dimensionless).
    max_gain_interval : tuple of float
        Its interval at ``level``.
    exponent : float
        ``m`` (fitted, or the prior's when not fitted).
    exponent_interval : tuple of float or None
        Its interval; None when ``m`` was held.
    initial_temperature_C : ndarray (3,)
        Fitted initial temperatures (°C).
    rms_K : float
        RMS output error (K).
    level : float
        Confidence level of the intervals.
    n_samples : int
        Number of temperature samples fitted.
    """

    max_gain: float
    max_gain_interval: tuple[float, float]
    exponent: float
    exponent_interval: tuple[float, float] | None
    initial_temperature_C: np.ndarray
    rms_K: float
    level: float
    n_samples: int

    def contains(self, max_gain: float) -> bool:
        """Whether ``max_gain`` lies in the fitted interval."""
        lo, hi = self.max_gain_interval
        return lo <= max_gain <= hi


def fan_step_inputs(n_fans: int, h: float, power_W: Any, duties: tuple[float, ...] = (
        0.3, 0.6, 1.0), warm_s: float = 60.0, on_s: float = 30.0, off_s: float = 30.0,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """A fan-step experiment: heaters held at ``power_W`` throughout; after ``warm_s`` the
    fans step to each duty for ``on_s`` and back to 0 for ``off_s``.

    Several duties make the exponent identifiable; one duty identifies ``g_max`` only
    (with ``m`` held). Returns heater powers (K, 3) in W and fan duties (K, n_fans).
    """
    seg = [np.zeros(round(warm_s / h))]
    for d in duties:
        seg += [np.full(round(on_s / h), float(d)), np.zeros(round(off_s / h))]
    v = np.concatenate(seg)
    P = np.broadcast_to(np.asarray(power_W, float), (v.size, 3)).copy()
    return P, np.repeat(v[:, None], n_fans, axis=1)


def fit_fan_gain(T_meas: Any, P: Any, v: Any, step: ThermalStep, prior: FanModel,
                 fit_exponent: bool = False, level: float = 0.95) -> FanGainFit:
    """Fit ``g_max`` (and ``m``) to logged temperatures under held powers and fan duties.

    Parameters
    ----------
    T_meas : array_like (K+1, 3)
        Measured temperatures at the step instants (°C).
    P : array_like (K, 3)
        Heater powers held over each step (W).
    v : array_like (K, count)
        Fan duties held over each step (fans at rest before the log).
    step : ThermalStep
        Still-air thermal constants and the log's step ``h``.
    prior : FanModel
        Placement, spin-up and power (held), and the initial guess of ``g_max`` and ``m``.
    fit_exponent : bool
        Fit ``m`` as well (needs steps at several duties).
    level : float
        Confidence level of the intervals.

    Returns
    -------
    FanGainFit
    """
    T_meas = np.asarray(T_meas, float)
    n_th = 2 if fit_exponent else 1

    def model_of(x: np.ndarray) -> FanModel:
        return replace(prior, max_gain=float(x[0]),
                       exponent=float(x[1]) if fit_exponent else prior.exponent)

    def residual(x: np.ndarray) -> np.ndarray:
        run = simulate_thermal(step, model_of(x), P, v, x[n_th:])
        return (run.T - T_meas).ravel()

    x0 = np.concatenate([[max(prior.max_gain, 0.1)], [prior.exponent] if fit_exponent else [],
                         T_meas[0]])
    lo = np.concatenate([[0.0], [0.1] if fit_exponent else [], np.full(3, -np.inf)])
    hi = np.concatenate([[20.0], [1.5] if fit_exponent else [], np.full(3, np.inf)])
    res = least_squares(residual, x0, bounds=(lo, hi), x_scale="jac", method="trf")
    r = res.fun
    dof = max(r.size - res.x.size, 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(res.jac.T @ res.jac)
    z = float(norm.ppf(0.5 + level / 2))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    g, m = float(res.x[0]), float(res.x[1]) if fit_exponent else prior.exponent
    return FanGainFit(
        max_gain=g, max_gain_interval=(g - z * float(sd[0]), g + z * float(sd[0])), exponent=m,
        exponent_interval=(m - z * float(sd[1]), m + z * float(sd[1])) if fit_exponent else None,
        initial_temperature_C=res.x[n_th:].copy(), rms_K=float(np.sqrt(np.mean(r * r))),
        level=level, n_samples=int(r.size))
