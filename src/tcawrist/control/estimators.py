"""Temperature estimators: where the NMPC's TCA temperatures come from.

The TCA temperatures are not measured. :class:`OpenLoopThermal` is what the paper does:
propagate the thermal model, Eq. (1), with the powers sent. It is exact on the nominal
model and drifts under any model error (wind, a different conductance or thermal mass):
nothing corrects it. :class:`ThermalEkf` is an extended Kalman filter on the same thermal
model whose measurement is the IMU's top view ``theta (cos phi, sin phi)``, predicted
from the temperatures by the static equilibrium of the wrist (the mechanics settle in
~0.1 s, the temperatures in ~35 s, so the pose is, to ~0.01°, the static pose of the
current temperatures: docs/nmpc.md). It corrects the *differential* temperatures, the
ones that bend the wrist; the common mode (all three TCAs hotter by the same amount)
leaves the pose unchanged and is unobservable from it: there the EKF is as good as the
open-loop model. Both use the exact zero-order-hold discretisation of Eq. (1).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from tcawrist.model.compiled import BufferedFunction, compile_functions
from tcawrist.model.kinematics import top_view
from tcawrist.model.statics import StaticSolver, static_symbolic
from tcawrist.model.thermal import ThermalStep
from tcawrist.model.wrist import WristModel

__all__ = ["TemperatureEstimator", "OpenLoopThermal", "ThermalEkf", "top_view"]


@runtime_checkable
class TemperatureEstimator(Protocol):
    """Estimates the three TCA temperatures once per control period."""

    dt: float

    def reset(self, temperatures: np.ndarray | None = None) -> None:
        """Restart from ``temperatures`` (°C; default: ambient)."""
        ...

    def update(self, u_sent: np.ndarray | None, measurement: tuple[float, float]
               ) -> np.ndarray:
        """Advance one period under the powers sent during it, then use the measurement.

        Parameters
        ----------
        u_sent
            Powers (W) held over the period that just ended; ``None`` on the first call.
        measurement
            IMU reading ``(theta, phi)`` (rad) at its end.

        Returns
        -------
        ndarray
            Temperature estimate (°C), shape (3,).
        """
        ...


class OpenLoopThermal:
    """Eq. (1) propagated with the powers sent (the paper's temperature feedback).

    Parameters
    ----------
    model
        The controller's model (its thermal constants are used).
    dt
        Control period (s).
    """

    def __init__(self, model: WristModel, dt: float = 0.1) -> None:
        self.dt = float(dt)
        self.thermal = ThermalStep.of(model.params, self.dt)
        self.temperatures = np.full(3, self.thermal.ambient)

    def reset(self, temperatures: np.ndarray | None = None) -> None:
        """Restart from ``temperatures`` (°C; default: ambient)."""
        self.temperatures = (np.full(3, self.thermal.ambient) if temperatures is None
                             else np.array(temperatures, dtype=float))

    def update(self, u_sent: np.ndarray | None, measurement: tuple[float, float]
               ) -> np.ndarray:
        """Propagate Eq. (1) over one period; the measurement is not used."""
        if u_sent is not None:
            self.temperatures = self.thermal.step(self.temperatures, np.asarray(u_sent))
        return self.temperatures.copy()


def ekf_prediction(x: ca.SX, P: ca.SX, u: ca.SX, lam0: ca.SX, cth0: ca.SX, ta: ca.SX,
                   h: ca.SX, Q: ca.SX, i_s: int | None, i_m: int | None,
                   mult: ca.SX | float = 1.0) -> tuple[ca.SX, ca.SX]:
    """The EKF's prediction over one period as CasADi expressions: Eq. (1)'s exact step with
    the scales ``s``, ``m`` and a conductance multiplier ``mult`` (a fan's; 1: none), and its
    Jacobian (:meth:`~tcawrist.model.thermal.ThermalStep.step_scaled_with`'s law and
    derivatives). Shared by the compiled updates of :class:`ThermalEkf` and the fan EKF.
    Returns ``(x+, P+)``."""
    n = x.shape[0]
    s = x[i_s] if i_s is not None else 1.0
    m = x[i_m] if i_m is not None else 1.0
    lam, cth = s * mult * lam0, m * cth0
    a = ca.exp(-h * lam / cth)
    dT = x[:3] - ta
    ss = u / lam
    nxt = ta + a * (dT - ss) + ss
    d_s = (-(h * mult * lam0 / cth) * a) * (dT - ss) - (1.0 - a) * ss / s
    d_m = ((h * lam / (cth * m)) * a) * (dT - ss)
    F = ca.SX.eye(n)
    for i in range(3):
        F[i, i] = ca.exp((-h * lam0[i] / cth0[i]) * (mult if isinstance(mult, float)
                                                      else mult[i]) * (s / m))
        if i_s is not None:
            F[i, i_s] = d_s[i]
        if i_m is not None:
            F[i, i_m] = d_m[i]
    return ca.vertcat(nxt, x[3:]), F @ P @ F.T + Q


def ekf_correction(static: ca.Function, x1: ca.SX, P1: ca.SX, yv: ca.SX, par: ca.SX,
                   R: ca.SX, ta: ca.SX, i_s: int | None, i_m: int | None, i_b: int | None
                   ) -> tuple[ca.SX, ca.SX, ca.SX]:
    """The EKF's correction with the IMU's top view, as CasADi expressions: the numpy
    arithmetic of :meth:`ThermalEkf.update` in the same order (the static top view and its
    Jacobian, the 2x2 innovation inverse, the Joseph update, the clamps). Shared by the
    compiled updates of :class:`ThermalEkf` and the fan EKF. Returns ``(x+, P+, innovation)``.
    """
    n = x1.shape[0]
    _, z, Cz = static(x1[:3], par)
    C = ca.horzcat(Cz, ca.SX.zeros(2, n - 3))
    if i_b is not None:
        C[:, i_b:i_b + 2] = ca.SX.eye(2)
        z = z + x1[i_b:i_b + 2]
    y = ca.vertcat(yv[0] * ca.cos(yv[1]), yv[0] * ca.sin(yv[1]))
    CP = C @ P1
    S = CP @ C.T + R
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    S_inv = ca.vertcat(ca.horzcat(S[1, 1], -S[0, 1]), ca.horzcat(-S[1, 0], S[0, 0])) / det
    K = (S_inv @ CP).T
    innov = y - z
    x2 = x1 + K @ innov
    IKC = ca.SX.eye(n) - K @ C
    P2 = IKC @ P1 @ IKC.T + K @ R @ K.T
    x3 = ca.vertcat(ca.fmax(x2[:3], ta), x2[3:])
    for i in (i_s, i_m):
        if i is not None:
            x3[i] = ca.fmin(ca.fmax(x3[i], 0.2), 5.0)
    return x3, P2, innov


@cache
def _ekf_update(n: int, i_s: int | None, i_m: int | None, i_b: int | None) -> ca.Function:
    """:meth:`ThermalEkf.update` of one state layout as one compiled CasADi call.

    The same arithmetic in the same order as the numpy code (predict with
    :meth:`ThermalStep.step_scaled`'s law and derivatives, the static top view and its
    Jacobian, the 2x2 innovation inverse, the Joseph update, the clamps); the constants
    (conductances, thermal masses, ambient, step, noise matrices, model parameters) are
    inputs, so one library serves every model of a layout.
    ``(x, P, u, has_u, y, p, lam, cth, ta, h, Q, R) -> (x+, P+, innovation)``.
    """
    static = static_symbolic()
    x, P = ca.SX.sym("x", n), ca.SX.sym("P", n, n)
    u, has_u, yv = ca.SX.sym("u", 3), ca.SX.sym("has_u"), ca.SX.sym("y", 2)
    par = ca.SX.sym("p", static.size1_in(1))
    lam0, cth0 = ca.SX.sym("lam", 3), ca.SX.sym("cth", 3)
    ta, h = ca.SX.sym("ta"), ca.SX.sym("h")
    Q, R = ca.SX.sym("Q", n, n), ca.SX.sym("R", 2, 2)
    xp, Pp = ekf_prediction(x, P, u, lam0, cth0, ta, h, Q, i_s, i_m)
    x1 = ca.if_else(has_u > 0, xp, x)
    P1 = ca.if_else(has_u > 0, Pp, P)
    x3, P2, innov = ekf_correction(static, x1, P1, yv, par, R, ta, i_s, i_m, i_b)
    name = f"ekf_update_{n}_{i_s}_{i_m}_{i_b}".replace("None", "x")
    f = ca.Function(name, [x, P, u, has_u, yv, par, lam0, cth0, ta, h, Q, R],
                    [x3, P2, innov])
    return compile_functions(f"tcawrist_{name}", [f])[name]


class ThermalEkf:
    """Extended Kalman filter of the temperatures from the IMU pose.

    State: the three temperatures (°C), and optionally a common conductance scale ``s``
    (``lambda_i -> s lambda_i``: wind, convection) and a top-view offset ``b`` (rad: a
    pose offset the static model does not have, e.g. unequal TCA pretension). Process:
    the exact discretisation of Eq. (1) plus white noise (``s`` and ``b`` random walks).
    Measurement: the top view (rad) through the static equilibrium map plus ``b``, with
    the map's exact Jacobian (compiled CasADi).

    The common-mode temperature does not move the wrist; with ``s`` in the state it
    becomes observable through the cooling rate of the *differential* temperatures (the
    pose decays faster when the conductance is larger), so a uniform conductance error
    is corrected too. ``b`` and the temperatures are told apart by the thermal dynamics
    (an offset does not respond to the powers).

    Parameters
    ----------
    model
        The controller's model (derived variant).
    dt
        Control period (s).
    process_std_K
        Process noise of each temperature (K per sqrt(s)): how fast the model may be wrong.
    measurement_std_deg
        Noise of each top-view component (deg): IMU noise plus unmodelled vibration.
    initial_std_K
        Initial standard deviation of the temperatures (K).
    estimate_conductance
        Add the conductance scale ``s`` (initial 1 +- ``conductance_std``) to the state.
    estimate_offset
        Add the top-view offset ``b`` (initial 0 +- ``offset_std_deg``) to the state.
    conductance_std, conductance_rate_std
        Initial std of ``s`` and its random walk (per sqrt(s)).
    offset_std_deg, offset_rate_std_deg
        Initial std of ``b`` (deg) and its random walk (deg per sqrt(s)).
    estimate_thermal_mass
        Add a common thermal-mass scale ``m`` (``C_th,i -> m C_th,i``, initial
        1 +- ``thermal_mass_std``) to the state: with ``s`` it learns the thermal time
        constant ``tau = m C_th / (s lambda)`` and the static gain ``c / (s lambda)`` —
        the two combinations a pose-only measurement observes (docs/robust_control.md).
    thermal_mass_std, thermal_mass_rate_std
        Initial std of ``m`` and its random walk (per sqrt(s)).
    compiled
        Run :meth:`update` as one compiled CasADi call (default; the same arithmetic as
        the numpy code, which ``False`` runs: docs/nmpc.md, "Speed").
    """

    def __init__(self, model: WristModel, dt: float = 0.1, process_std_K: float = 0.05,
                 measurement_std_deg: float = 0.1, initial_std_K: float = 1.0, *,
                 estimate_conductance: bool = True, estimate_offset: bool = True,
                 conductance_std: float = 0.3, conductance_rate_std: float = 0.002,
                 offset_std_deg: float = 3.0, offset_rate_std_deg: float = 0.002,
                 estimate_thermal_mass: bool = False, thermal_mass_std: float = 0.3,
                 thermal_mass_rate_std: float = 0.002, compiled: bool = True) -> None:
        if not (process_std_K > 0 and measurement_std_deg > 0 and initial_std_K > 0):
            raise ValueError("ThermalEkf: noise levels must be > 0")
        self.dt = float(dt)
        self.thermal = ThermalStep.of(model.params, self.dt)
        self.estimate_conductance, self.estimate_offset = estimate_conductance, estimate_offset
        self.estimate_thermal_mass = estimate_thermal_mass
        n_s, n_m = int(estimate_conductance), int(estimate_thermal_mass)
        self._n = 3 + n_s + n_m + 2 * int(estimate_offset)
        self._is = 3 if estimate_conductance else None
        self._im = 3 + n_s if estimate_thermal_mass else None
        self._ib = 3 + n_s + n_m if estimate_offset else None
        q = [process_std_K**2] * 3
        p0 = [initial_std_K**2] * 3
        if estimate_conductance:
            q.append(conductance_rate_std**2)
            p0.append(conductance_std**2)
        if estimate_thermal_mass:
            q.append(thermal_mass_rate_std**2)
            p0.append(thermal_mass_std**2)
        if estimate_offset:
            q += [math.radians(offset_rate_std_deg) ** 2] * 2
            p0 += [math.radians(offset_std_deg) ** 2] * 2
        self._Q = np.diag(q) * self.dt
        self._P0 = np.diag(p0)
        self._R = np.eye(2) * math.radians(measurement_std_deg) ** 2
        self._static = StaticSolver(model)
        self.innovation = np.zeros(2)
        self._I = np.eye(self._n)
        self._d3 = (np.arange(3), np.arange(3))
        self._rate = -self.dt * self.thermal.lam / self.thermal.c_th
        self._C = np.zeros((2, self._n))
        if self._ib is not None:
            self._C[:, self._ib:self._ib + 2] = np.eye(2)
        # the update as one compiled call (the numpy code below is its reference); a
        # subclass with its own prediction keeps the numpy path
        self._compiled: BufferedFunction | None = None
        if compiled and type(self)._predict is ThermalEkf._predict:
            f = BufferedFunction(_ekf_update(self._n, self._is, self._im, self._ib))
            ins = f.inputs
            ins[5][:, 0] = self._static.model.p
            ins[6][:, 0], ins[7][:, 0] = self.thermal.lam, self.thermal.c_th
            ins[8][0, 0], ins[9][0, 0] = self.thermal.ambient, self.thermal.h
            ins[10][...], ins[11][...] = self._Q, self._R
            self._compiled = f
        self.reset()

    @property
    def conductance_scale(self) -> float:
        """Estimated common conductance scale (1 if not estimated)."""
        return float(self._x[self._is]) if self._is is not None else 1.0

    @property
    def thermal_mass_scale(self) -> float:
        """Estimated common thermal-mass scale (1 if not estimated)."""
        return float(self._x[self._im]) if self._im is not None else 1.0

    def time_scale_bound(self, z: float = 3.0, margin: float = 0.05) -> float | None:
        """An upper bound on the plant's thermal time constant relative to the model's.

        ``tau / tau_model = m / s`` is what the pose observes (with ``lambda``'s and
        ``C_th``'s scales ``s`` and ``m``); the bound is its estimate times
        ``exp(z sigma) (1 + margin)``, ``sigma`` the EKF's standard deviation of
        ``ln m - ln s``. Large while the filter is unsure (its initial spread gives ~3.5),
        it shrinks as the scales are learned. ``None`` unless both scales are estimated.
        :meth:`tcawrist.control.safety.ThermalGuard.set_time_scale` takes it.
        """
        if self._is is None or self._im is None:
            return None
        s, m = float(self._x[self._is]), float(self._x[self._im])
        P = self.covariance
        i, j = self._is, self._im
        var = P[j, j] / (m * m) + P[i, i] / (s * s) - 2.0 * P[i, j] / (m * s)
        return (m / s) * math.exp(z * math.sqrt(max(var, 0.0))) * (1.0 + margin)

    @property
    def output_offset(self) -> np.ndarray:
        """Estimated top-view offset (rad; zeros if not estimated)."""
        return self._x[self._ib:self._ib + 2].copy() if self._ib is not None else np.zeros(2)

    @property
    def temperatures(self) -> np.ndarray:
        """Temperature estimate (°C)."""
        return self._x[:3].copy()

    def reset(self, temperatures: np.ndarray | None = None) -> None:
        """Restart from ``temperatures`` (°C; default: ambient), ``s = 1``, ``b = 0``."""
        self._x = np.zeros(self._n)
        self._x[:3] = (self.thermal.ambient if temperatures is None
                       else np.asarray(temperatures, dtype=float))
        for i in (self._is, self._im):
            if i is not None:
                self._x[i] = 1.0
        self.covariance = self._P0.copy()
        self.innovation = np.zeros(2)

    def predicted_top_view(self, temperatures: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Static top view (rad) of ``temperatures`` and its Jacobian (2 x 3)."""
        return self._static.top_view(temperatures)

    def _predict(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State one period later and the process Jacobian."""
        s = float(x[self._is]) if self._is is not None else 1.0
        m = float(x[self._im]) if self._im is not None else 1.0
        xn = x.copy()
        xn[:3], d_s, d_m = self.thermal.step_scaled(x[:3], u, s, m)
        F = self._I.copy()
        F[self._d3] = np.exp(self._rate * (s / m))
        if self._is is not None:
            F[:3, self._is] = d_s
        if self._im is not None:
            F[:3, self._im] = d_m
        return xn, F

    def _load_compiled(self, f: BufferedFunction, measurement: tuple[float, float]
                       ) -> list[np.ndarray]:
        """State, covariance and reading into a compiled update's inputs 0, 1 and 4 (the
        layout this update and the fan EKF's share); returns the inputs."""
        ins = f.inputs
        ins[0][:, 0] = self._x
        ins[1][...] = self.covariance
        ins[4][0, 0], ins[4][1, 0] = measurement[0], measurement[1]
        return ins

    def _store_compiled(self, f: BufferedFunction) -> np.ndarray:
        """State, covariance and innovation from a compiled update's outputs 0-2; returns
        the temperature estimate (°C)."""
        out = f.outputs
        self._x = out[0][:, 0].copy()
        self.covariance = out[1].copy()
        self.innovation = out[2][:, 0].copy()
        return self._x[:3].copy()

    def update(self, u_sent: np.ndarray | None, measurement: tuple[float, float]
               ) -> np.ndarray:
        """Predict with the powers sent, then correct with the IMU reading."""
        f = self._compiled
        if f is not None:
            ins = self._load_compiled(f, measurement)
            if u_sent is None:
                ins[3][0, 0] = 0.0
            else:
                ins[3][0, 0] = 1.0
                ins[2][:, 0] = u_sent
            f.evaluate()
            return self._store_compiled(f)
        x, P = self._x, self.covariance
        if u_sent is not None:
            x, F = self._predict(x, np.asarray(u_sent, float))
            P = F @ P @ F.T + self._Q
        z, Cz = self.predicted_top_view(x[:3])
        C = self._C  # offset columns set once in __init__
        C[:, :3] = Cz
        if self._ib is not None:
            z = z + x[self._ib:self._ib + 2]
        th, ph = float(measurement[0]), float(measurement[1])
        y = np.array([th * math.cos(ph), th * math.sin(ph)])
        CP = C @ P
        S = CP @ C.T + self._R
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        S_inv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
        K = (S_inv @ CP).T  # P C' S^-1 (P, S symmetric)
        self.innovation = y - z
        x = x + K @ self.innovation
        IKC = self._I - K @ C
        P = IKC @ P @ IKC.T + K @ self._R @ K.T  # Joseph form: stays symmetric PSD
        # with non-negative powers a TCA is never colder than the ambient
        x[:3] = np.maximum(x[:3], self.thermal.ambient)
        for i in (self._is, self._im):
            if i is not None:
                x[i] = min(max(x[i], 0.2), 5.0)
        self._x, self.covariance = x, P
        return self.temperatures
