"""The temperature EKF of a wrist with fans: fed the fan duties, so that a conductance that
moves on purpose is not mistaken for a model error (docs/fans.md).

:class:`FanThermalEkf` is :class:`~tcawrist.control.estimators.ThermalEkf` whose process
model is the exact step of Eq. (1) with the fan's conductance multiplier
``lambda_i -> s lambda_i (1 + g_i)`` held over each period
(:meth:`~tcawrist.model.thermal.ThermalStep.step_scaled_with`). ``g_i`` comes from the
model's fan law (:mod:`tcawrist.model.fan`) at the mean fan speed over the period, and the
speed follows the applied duties through the model's spin-up lag (exact ZOH). Everything
else — the measurement through the static pose map, the conductance and thermal-mass
scales ``s`` and ``m``, the pose offset — is the parent's: ``s`` and ``m`` now scale the
still-air constants under the known fan multiplier.

:meth:`FanThermalEkf.update` runs as one compiled CasADi call (:func:`_fan_ekf_update`: the
fan speeds' step, the multiplier and the parent's update with the multiplier in its
prediction, the same arithmetic as the numpy code, which ``compiled=False`` runs).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from tcawrist.control.estimators import ThermalEkf, ekf_correction, ekf_prediction
from tcawrist.model.compiled import BufferedFunction, compile_functions
from tcawrist.model.fan import LINEAR_BELOW, FanModel, shape
from tcawrist.model.statics import static_symbolic
from tcawrist.model.wrist import WristModel

__all__ = ["FanThermalEkf"]


def _speed_lag(fan: FanModel, dt: float) -> tuple[float, float]:
    """:meth:`~tcawrist.model.fan.FanModel.speed_step` over ``dt`` as ``s_next = v + (s - v)
    e`` and ``s_mean = v + (s - v) rho``: ``(e, rho)``, ``(0, 0)`` without a lag."""
    if fan.spin_up_s <= 0.0:
        return 0.0, 0.0
    r = dt / fan.spin_up_s
    return math.exp(-r), (-math.expm1(-r)) / r


@cache
def _fan_ekf_update(n: int, i_s: int | None, i_m: int | None, i_b: int | None, nf: int,
                    compiled: bool = True) -> ca.Function:
    """:meth:`FanThermalEkf.update` of one state layout and fan count as one CasADi call.

    The fan speeds' exact ZOH step (:meth:`~tcawrist.model.fan.FanModel.speed_step`), the
    multiplier of the fan law (:meth:`~tcawrist.model.fan.FanModel.fan_multiplier`) at the
    mean speed, then :func:`tcawrist.control.estimators._ekf_update`'s arithmetic with the
    multiplier in the prediction (:meth:`FanThermalEkf._predict`, :meth:`~tcawrist.model
    .thermal.ThermalStep.step_scaled_with`). The constants are inputs, so one library
    serves every model of a layout. ``(x, P, u, v, y, p, lam, cth, ta, h, Q, R, speeds,
    lag, k, W, exponent) -> (x+, P+, innovation, speeds+, multiplier)``; ``lag = (e,
    rho)``: the speed's decay over a period and its mean's weight (0, 0 without a lag);
    ``k`` the gains ``g_max k_i``, ``W`` the mixing (3 x nf). Called only with the
    inputs applied (the first call, without them, runs the parent's numpy code).
    """
    static = static_symbolic()
    x, P = ca.SX.sym("x", n), ca.SX.sym("P", n, n)
    u, v, yv = ca.SX.sym("u", 3), ca.SX.sym("v", nf), ca.SX.sym("y", 2)
    par = ca.SX.sym("p", static.size1_in(1))
    lam0, cth0 = ca.SX.sym("lam", 3), ca.SX.sym("cth", 3)
    ta, h = ca.SX.sym("ta"), ca.SX.sym("h")
    Q, R = ca.SX.sym("Q", n, n), ca.SX.sym("R", 2, 2)
    spd, lag = ca.SX.sym("speeds", nf), ca.SX.sym("lag", 2)
    k, W, expo = ca.SX.sym("k", 3), ca.SX.sym("W", 3, nf), ca.SX.sym("exponent")
    # the fans: speed step and the multiplier at the mean speed
    vc = ca.fmin(ca.fmax(v, 0.0), 1.0)
    s_next = vc + (spd - vc) * lag[0]
    s_mean = vc + (spd - vc) * lag[1]
    G = shape(ca.fmin(ca.fmax(s_mean, 0.0), 1.0), expo, LINEAR_BELOW)
    mult = 1.0 + k * ca.mtimes(W, G)
    # the prediction with the multiplier (ThermalStep.step_scaled_with)
    x1, P1 = ekf_prediction(x, P, u, lam0, cth0, ta, h, Q, i_s, i_m, mult)
    # the correction (ThermalEkf.update)
    x3, P2, innov = ekf_correction(static, x1, P1, yv, par, R, ta, i_s, i_m, i_b)
    name = f"fan_ekf_update_{n}_{i_s}_{i_m}_{i_b}_f{nf}".replace("None", "x")
    f = ca.Function(name, [x, P, u, v, yv, par, lam0, cth0, ta, h, Q, R, spd, lag, k, W,
                           expo], [x3, P2, innov, s_next, mult])
    if not compiled:
        return f
    return compile_functions(f"tcawrist_{name}", [f])[name]


class FanThermalEkf(ThermalEkf):
    """:class:`ThermalEkf` with the fan multiplier in its process model.

    Parameters
    ----------
    model
        The controller's model, with a ``[fan]`` section.
    dt
        Control period (s).
    compiled
        Run :meth:`update` as one compiled CasADi call (default; :func:`_fan_ekf_update`,
        the same arithmetic as the numpy code, which ``False`` runs); ``"interpreted"``:
        the same call in CasADi's interpreter (no C compile).
    **kwargs
        As :class:`~tcawrist.control.estimators.ThermalEkf`.

    Attributes
    ----------
    fan_speeds : ndarray (n_fans,)
        Estimated fan speeds (fraction of full), from the applied duties.
    multiplier : ndarray (3,)
        Conductance multiplier used in the last prediction.
    """

    def __init__(self, model: WristModel, dt: float = 0.1, *, compiled: bool | str = True,
                 **kwargs: Any) -> None:
        fan = FanModel.of(model.params)
        if fan is None:
            raise ValueError(f"FanThermalEkf: parameter set {model.params.name!r} has no "
                             f"[fan] section; use ThermalEkf")
        self.fan = fan
        self.n_fans = fan.count
        self.fan_speeds = np.zeros(self.n_fans)
        self.multiplier = np.ones(3)
        super().__init__(model, dt, **kwargs)
        # the update as one call (the numpy code is its reference)
        self._fan_compiled: BufferedFunction | None = None
        if compiled:
            f = BufferedFunction(_fan_ekf_update(self._n, self._is, self._im, self._ib,
                                                 self.n_fans, compiled is True))
            ins = f.inputs
            ins[5][:, 0] = self._static.model.p
            ins[6][:, 0], ins[7][:, 0] = self.thermal.lam, self.thermal.c_th
            ins[8][0, 0], ins[9][0, 0] = self.thermal.ambient, self.thermal.h
            ins[10][...], ins[11][...] = self._Q, self._R
            ins[13][:, 0] = _speed_lag(fan, self.dt)
            ins[14][:, 0] = fan.max_gain * np.asarray(fan.gain_scale, float)
            ins[15][...] = fan.mixing
            ins[16][0, 0] = fan.exponent
            self._fan_compiled = f

    def reset(self, temperatures: np.ndarray | None = None) -> None:
        """:meth:`ThermalEkf.reset`, the fans at rest."""
        super().reset(temperatures)
        self.fan_speeds = np.zeros(self.n_fans)
        self.multiplier = np.ones(3)

    def _predict(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State one period later under heater powers ``u`` and the fan multiplier."""
        s = float(x[self._is]) if self._is is not None else 1.0
        m = float(x[self._im]) if self._im is not None else 1.0
        xn = x.copy()
        xn[:3], d_s, d_m = self.thermal.step_scaled_with(x[:3], u, s, m, self.multiplier)
        F = self._I.copy()
        F[self._d3] = np.exp(self._rate * self.multiplier * (s / m))
        if self._is is not None:
            F[:3, self._is] = d_s
        if self._im is not None:
            F[:3, self._im] = d_m
        return xn, F

    def update(self, u_sent: np.ndarray | None, measurement: tuple[float, float]
               ) -> np.ndarray:
        """Predict with the applied heater powers and fan duties (``3 + n_fans`` values;
        3 values: fans off), then correct with the IMU reading."""
        if u_sent is None:
            return super().update(None, measurement)
        u = np.asarray(u_sent, float).ravel()
        duty = u[3:] if u.size > 3 else np.zeros(self.n_fans)
        if duty.size != self.n_fans:
            raise ValueError(f"FanThermalEkf: expected 3 powers and {self.n_fans} fan duties, "
                             f"got {u.size} values")
        f = self._fan_compiled
        if f is not None:
            ins = self._load_compiled(f, measurement)
            ins[2][:, 0] = u[:3]
            ins[3][:, 0] = duty
            ins[12][:, 0] = self.fan_speeds
            f.evaluate()
            out = f.outputs
            self.fan_speeds = out[3][:, 0].copy()
            self.multiplier = out[4][:, 0].copy()
            return self._store_compiled(f)
        self.fan_speeds, mean = self.fan.speed_step(self.fan_speeds, duty, self.dt)
        self.multiplier = self.fan.fan_multiplier(mean)
        return super().update(u[:3], measurement)
