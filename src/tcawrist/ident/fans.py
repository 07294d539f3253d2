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

**From the pose alone** (:func:`fit_fan_gain_pose`; a rig measures no temperature). The
mechanics settle in ~0.1 s and the temperatures in tens of seconds, so the logged pose is
the static equilibrium of the three temperatures (:mod:`tcawrist.model.statics`) to well
within the IMU noise. The fit simulates the temperatures under the logged heater powers
and fan duties (:func:`~tcawrist.model.fan.simulate_thermal`, from thermal rest) and maps
them through the model's static map to the top view ``theta (cos phi, sin phi)``. The
pose determines the fan gain because a fan changes the temperature rise ``P / (lambda_0
(1 + g))`` that the bend follows, at unequal heater powers (equal powers keep the wrist
straight: the pose sees nothing). Two nuisance parameters keep ``g`` unbiased by what the
passive identification left: a heat-force scale ``kappa`` (the bend is linear in
``c_i dT_i``, so ``kappa`` is the error of ``c`` or of the still-air gain, pinned by the
fan-off segments) and a constant top-view offset (IMU mounting, rest-pose spread).
``C_th / lambda_0`` is held (the passive time constant, identified first).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import norm

from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep

__all__ = ["FanGainFit", "FanPoseFit", "fan_step_inputs", "fit_fan_gain",
           "fit_fan_gain_pose", "static_top_view", "FanFitError"]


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


class FanFitError(ValueError):
    """A fan-step log that cannot identify the fan gain; the message names the fix."""


@dataclass(frozen=True)
class FanPoseFit:
    """Fan gain fitted to a pose log through the static map, with intervals.

    Attributes
    ----------
    max_gain, max_gain_interval
        ``g_max`` and its interval at ``level``.
    exponent, exponent_interval
        ``m`` (fitted, or the prior's) and its interval (None when held).
    heat_scale
        The fitted nuisance ``kappa`` on the temperature rise seen by the statics (1: the
        passive identification's heat force was right).
    offset_rad
        The fitted constant top-view offset (2,), rad.
    rms_rad
        RMS top-view residual (rad, per component).
    level
        Confidence level of the intervals.
    n_samples
        Pose samples fitted.
    """

    max_gain: float
    max_gain_interval: tuple[float, float]
    exponent: float
    exponent_interval: tuple[float, float] | None
    heat_scale: float
    offset_rad: np.ndarray
    rms_rad: float
    level: float
    n_samples: int

    def contains(self, max_gain: float) -> bool:
        """Whether ``max_gain`` lies in the fitted interval."""
        lo, hi = self.max_gain_interval
        return lo <= max_gain <= hi


TopView = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def static_top_view(model: Any) -> TopView:
    """The static map of a (derived-variant) :class:`~tcawrist.model.WristModel`:
    temperatures (3,) in °C -> top view ``theta (cos phi, sin phi)`` (2,) in rad and its
    Jacobian (2, 3) (:func:`tcawrist.model.statics.static_function`)."""
    from tcawrist.model.compiled import BufferedFunction
    from tcawrist.model.statics import check_model, static_function

    check_model(model)
    f = BufferedFunction(static_function(1))
    p = np.asarray(model.p, float)

    def top_view(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, z, dz = f(np.asarray(T, float), p)
        return z.ravel().copy(), np.array(dz, float).reshape(2, 3)

    return top_view


def fit_fan_gain_pose(z_meas: Any, P: Any, v: Any, step: ThermalStep, prior: FanModel,
                      top_view: TopView, fit_exponent: bool = False, level: float = 0.95,
                      T0: Any | None = None) -> FanPoseFit:
    """Fit ``g_max`` (and ``m``) to a logged top view under held powers and fan duties.

    Output error through the static map (module docstring): residuals
    ``z(T_amb + kappa (T_k(g, m) - T_amb)) + offset - z_meas,k`` over every sample, with
    ``kappa`` and the offset as nuisance parameters; the exact derivative of the static
    map times a forward difference of the thermal run in ``g`` (and ``m``).

    Parameters
    ----------
    z_meas : array_like (K+1, 2)
        Measured top view ``theta (cos phi, sin phi)`` at the step instants (rad).
    P : array_like (K, 3)
        Heater powers held over each step (W).
    v : array_like (K, count)
        Fan duties held over each step (fans at rest before the log).
    step : ThermalStep
        Still-air thermal constants and the log's step ``h``.
    prior : FanModel
        Placement, spin-up and power (held), and the initial guess of ``g_max`` and ``m``.
    top_view : callable
        The static map, e.g. :func:`static_top_view` of the passively identified model.
    fit_exponent : bool
        Fit ``m`` as well (needs steps at several duties).
    level : float
        Confidence level of the intervals.
    T0 : array_like (3,), optional
        Temperatures at the first sample (°C); default: ambient (a log from thermal rest).

    Returns
    -------
    FanPoseFit

    Raises
    ------
    FanFitError
        No fan step in the log, or a pose that does not see the fans (equal heater powers).
    """
    z_meas = np.asarray(z_meas, float)
    P = np.atleast_2d(np.asarray(P, float))
    V = np.asarray(v, float).reshape(P.shape[0], -1)
    if z_meas.shape != (P.shape[0] + 1, 2):
        raise FanFitError(f"fit_fan_gain_pose: {z_meas.shape[0]} pose samples for "
                          f"{P.shape[0]} steps; give one more sample than steps")
    if float(np.ptp(V)) < 0.05:
        raise FanFitError("no fan step in the log (the fan duties vary by less than 0.05); "
                          "record a log with fan steps (tcawrist.ident.fans.fan_step_inputs)")
    amb = step.ambient
    T_start = np.full(3, amb) if T0 is None else np.asarray(T0, float)
    n_th = 2 if fit_exponent else 1

    def model_of(x: np.ndarray) -> FanModel:
        return replace(prior, max_gain=float(x[0]),
                       exponent=float(x[1]) if fit_exponent else prior.exponent)

    cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def temps(th: np.ndarray) -> np.ndarray:
        return simulate_thermal(step, model_of(th), P, V, T_start).T

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            T = temps(x[:n_th])
            Te = amb + x[n_th] * (T - amb)
            zs, dzs = zip(*(top_view(t) for t in Te), strict=True)
            cache[key] = (T, np.asarray(zs), np.asarray(dzs))
        return cache[key]

    def residual(x: np.ndarray) -> np.ndarray:
        _, z, _ = evaluate(x)
        return (z + x[n_th + 1:n_th + 3] - z_meas).ravel()

    def jacobian(x: np.ndarray) -> np.ndarray:
        T, _, dz = evaluate(x)
        n = z_meas.shape[0]
        J = np.zeros((2 * n, x.size))
        for j in range(n_th):
            dx = 1e-6 * max(1.0, abs(x[j]))
            xp = x[:n_th].copy()
            xp[j] += dx
            dT = x[n_th] * (temps(xp) - T) / dx
            J[:, j] = np.einsum("kij,kj->ki", dz, dT).ravel()
        J[:, n_th] = np.einsum("kij,kj->ki", dz, T - amb).ravel()
        J[0::2, n_th + 1] = 1.0
        J[1::2, n_th + 2] = 1.0
        return J

    x0 = np.concatenate([[max(prior.max_gain, 0.1)], [prior.exponent] if fit_exponent else [],
                         [1.0], z_meas[0] - top_view(T_start)[0]])
    lo = np.concatenate([[0.0], [0.1] if fit_exponent else [], [0.2], [-np.inf, -np.inf]])
    hi = np.concatenate([[20.0], [1.5] if fit_exponent else [], [5.0], [np.inf, np.inf]])
    J0 = jacobian(x0)
    if float(np.linalg.norm(J0[:, 0])) < 1e-9 * max(1.0, float(np.linalg.norm(J0))):
        raise FanFitError("the pose does not see the fans: with the heaters at equal powers "
                          "the wrist stays straight whatever the fans do; hold the heaters "
                          "at unequal powers (e.g. 1, 1.5 and 2 W)")
    res = least_squares(residual, x0, jac=jacobian, bounds=(lo, hi), x_scale="jac",
                        method="trf")
    r = res.fun
    dof = max(r.size - res.x.size, 1)
    s2 = float(r @ r) / dof
    J = jacobian(res.x)
    cov = s2 * np.linalg.pinv(J.T @ J)
    zq = float(norm.ppf(0.5 + level / 2))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    g = float(res.x[0])
    m = float(res.x[1]) if fit_exponent else prior.exponent
    return FanPoseFit(
        max_gain=g, max_gain_interval=(g - zq * float(sd[0]), g + zq * float(sd[0])),
        exponent=m,
        exponent_interval=(m - zq * float(sd[1]), m + zq * float(sd[1])) if fit_exponent
        else None,
        heat_scale=float(res.x[n_th]), offset_rad=res.x[n_th + 1:n_th + 3].copy(),
        rms_rad=float(np.sqrt(np.mean(r * r))), level=level, n_samples=int(z_meas.shape[0]))
