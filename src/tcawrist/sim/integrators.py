"""Zero-order-hold integrators of the compiled wrist model.

* ``adaptive``: SUNDIALS CVODES (variable-order BDF, adaptive step) through CasADi, with
  tolerances ``rtol = 1e-8``, ``atol = 1e-10`` by default: the reference ("truth").
* ``rk4``: classic fixed-step Runge-Kutta with ``substeps`` steps per control period
  (default 20, i.e. 5 ms at 0.1 s: the wrist's mechanical mode is ~7 Hz, so ``omega h``
  is ~0.2, far inside RK4's stability region). A period is one compiled call
  (:func:`tcawrist.model.wrist.period_function`: the substeps loop inside the C code).

Both integrate in the model's own coordinates (tilt for the default model) and hold the
input constant over each control period. :class:`PeriodStepper` advances one state period
by period (what a simulated plant does): for RK4 through preallocated buffers
(:class:`~tcawrist.model.compiled.BufferedFunction`), with the public polar state from
the same call.
"""

from __future__ import annotations

import math
from enum import StrEnum
from functools import cache

import casadi as ca
import numpy as np

from tcawrist.model.compiled import BufferedFunction
from tcawrist.model.errors import IntegrationError
from tcawrist.model.kinematics import STRAIGHT_TILT
from tcawrist.model.lagrangian import Coords
from tcawrist.model.wrist import WristModel

__all__ = ["Method", "IntervalIntegrator", "IntegrationError", "PeriodStepper"]


_TWO_PI = 2 * np.pi


def _polar_of_tilt(xi: list[float]) -> list[float]:
    """:func:`~tcawrist.model.wrist.tilt_to_polar_state` of one state, on Python floats.

    The pose ``(theta, phi)`` takes the same floating-point operations as the array
    version (numpy's ``arcsin`` and ``arctan2``, whose last bit can differ from the C
    library's; ``%`` on floats is ``np.mod``), so a measured pose is bit-identical; the
    rates use the C library's ``sin``/``cos``. About 20 times cheaper than the array
    version on one state.
    """
    tx, ty, dtx, dty = xi[0], xi[1], xi[2], xi[3]
    rho = math.sqrt(tx * tx + ty * ty)
    th = 2 * float(np.arcsin(min(max(rho, 0.0), 1.0)))
    ph = float(np.arctan2(ty, tx)) % _TWO_PI
    if rho <= STRAIGHT_TILT or ph >= _TWO_PI:
        ph = 0.0
    s, c = math.sin(th / 2), math.cos(th / 2)
    cp, sp = math.cos(ph), math.sin(ph)
    radial, tangential = dtx * cp + dty * sp, -dtx * sp + dty * cp
    if rho > STRAIGHT_TILT:
        dth, dph = 2 * radial / c, tangential / s
    else:
        dth, dph = 2 * float(np.hypot(dtx, dty)), 0.0
    return [th, ph, dth, dph, *xi[4:]]


def _polar_of_polar(xi: list[float]) -> list[float]:
    """:meth:`~tcawrist.model.wrist.WristModel.to_polar` of a polar-coordinate state."""
    return [xi[0], xi[1] % _TWO_PI, *xi[2:]]


class Method(StrEnum):
    """Integration method."""

    ADAPTIVE = "adaptive"
    RK4 = "rk4"


@cache
def _rk4_run(period: ca.Function, intervals: int) -> ca.Function:
    """``(x0, U[3 x intervals], p, h) -> X[7 x intervals]``: the compiled period, mapped."""
    if intervals == 1:
        return period
    return period.mapaccum(intervals)


class IntervalIntegrator:
    """Integrates a model over control periods with piecewise-constant inputs.

    Parameters
    ----------
    model
        The model to integrate (its parameters are fixed at construction).
    dt
        Control period (s).
    method
        ``"adaptive"`` or ``"rk4"``.
    substeps
        RK4 steps per period.
    rtol, atol
        Tolerances of the adaptive method.
    """

    def __init__(self, model: WristModel, dt: float = 0.1, method: Method | str = Method.ADAPTIVE,
                 substeps: int = 20, rtol: float = 1e-8, atol: float = 1e-10) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.model, self.dt, self.method = model, float(dt), Method(method)
        self.substeps, self.rtol, self.atol = int(substeps), rtol, atol
        self._grid_cache: dict[int | str, ca.Function] = {}

    def _opts(self) -> dict:
        return {"abstol": self.atol, "reltol": self.rtol, "max_num_steps": 100000}

    def _adaptive(self, n: int) -> ca.Function:
        """CVODES restarted at every period boundary (exact zero-order hold), mapped n times.

        One integrator over the whole output grid would step across the input
        discontinuities and lose ~1e-4 °C per period; restarting costs ~0.5 ms per period.
        """
        if n not in self._grid_cache:
            if "one" not in self._grid_cache:
                F = ca.integrator("F", "cvodes", self.model.dae, 0.0, self.dt, self._opts())
                X, U = ca.MX.sym("x", self.model.n_x), ca.MX.sym("u", self.model.n_u)
                P = ca.MX.sym("p", self.model.p_full.size)
                self._grid_cache["one"] = ca.Function("period", [X, U, P],
                                                      [F(x0=X, u=U, p=P)["xf"]])
            one = self._grid_cache["one"]
            self._grid_cache[n] = one if n == 1 else one.mapaccum(n)
        return self._grid_cache[n]

    def run(self, xi0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States after each of ``len(U)`` periods, in the model's coordinates.

        Parameters
        ----------
        xi0
            Initial state (model coordinates), shape (n_x,) (7 without fan speeds).
        U
            Inputs, shape (n, n_u): powers (W), then the fan duties; row k is held over
            period k.

        Returns
        -------
        ndarray
            Shape (n, n_x): the state at the end of each period.
        """
        U = np.atleast_2d(np.asarray(U, dtype=float))
        n, nx = U.shape[0], self.model.n_x
        if n == 0:
            return np.zeros((0, nx))
        if self.method is Method.ADAPTIVE:
            try:
                out = self._adaptive(n)(xi0, U.T, self.model.p_full)
            except RuntimeError as exc:
                msg = str(exc)
                flag = next((w for w in msg.replace('"', " ").split() if w.startswith("CV_")),
                            "solver error")
                where = msg[msg.find("At t ="):].split(",")[0] if "At t =" in msg else ""
                raise IntegrationError(
                    f"adaptive integrator failed ({flag}{'; ' + where if where else ''} "
                    f"into a {n}-period run): the model is ill-posed there or too stiff; "
                    "the printed ('paper') variant stalls near theta = 0") from None
        else:
            run = _rk4_run(self.model.rk4_period(self.substeps), n)
            out = run(xi0, U.T, self.model.p_full, self.dt / self.substeps)
        X = np.asarray(out, dtype=float).T.reshape(n, nx)
        if not np.all(np.isfinite(X)):
            bad = int(np.argmax(~np.all(np.isfinite(X), axis=1)))
            raise IntegrationError(f"integration produced NaN/inf in period {bad}")
        return X

    def step(self, xi: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The state one period later."""
        return self.run(xi, np.asarray(u, dtype=float)[None, :])[0]

    def stepper(self) -> PeriodStepper:
        """A :class:`PeriodStepper` of this integrator (state at the model's rest state)."""
        return PeriodStepper(self)


class PeriodStepper:
    """Holds one state and advances it one control period per call.

    For RK4 a period is one call of the compiled period function
    (:func:`~tcawrist.model.wrist.period_function`) through preallocated buffers; for the
    adaptive method it is :meth:`IntervalIntegrator.step`. The polar state is converted
    on Python floats (the same pose as :meth:`~tcawrist.model.wrist.WristModel.to_polar`,
    bit for bit).

    Parameters
    ----------
    integrator
        The integrator whose model, period and method are used.

    Attributes
    ----------
    xi : ndarray (n_x,)
        The state in the model's coordinates (read only: set it with :meth:`reset`).
    x : ndarray (n_x,)
        The same state in polar coordinates ``[theta, phi, dtheta, dphi, T1, T2, T3]``,
        then the fan speeds where the model has them (read only).
    """

    def __init__(self, integrator: IntervalIntegrator) -> None:
        self.integrator = integrator
        self._fast = integrator.method is Method.RK4
        self._polar = (_polar_of_tilt if integrator.model.coords is Coords.TILT
                       else _polar_of_polar)
        nx = integrator.model.n_x
        self.x = np.zeros(nx)
        if not self._fast:
            self.xi = np.zeros(nx)
        else:
            model = integrator.model
            self._fn = BufferedFunction(model.rk4_period(integrator.substeps))
            x_in, u_in, p_in, h_in = self._fn.inputs
            p_in[:, 0] = model.p_full
            h_in[...] = integrator.dt / integrator.substeps
            # the state lives in the function's input buffer: no copy per call
            self.xi, self._u_in = x_in.reshape(-1), u_in.reshape(-1)
            self._xf = self._fn.outputs[0].reshape(-1)
            self._eval = self._fn.evaluate
        self.reset(integrator.model.to_internal(integrator.model.rest_state()))

    def reset(self, xi: np.ndarray) -> None:
        """Set the state (model coordinates, shape (n_x,))."""
        xi = np.asarray(xi, dtype=float).reshape(self.x.size)
        self.xi[:] = xi
        self.x[:] = self._polar(self.xi.tolist())

    def advance(self, u: np.ndarray) -> None:
        """Integrate one period under ``u`` (W, then fan duties) held constant.

        Raises
        ------
        IntegrationError
            The state became NaN or infinite (the state is left as it was).
        """
        if not self._fast:
            self.xi[:] = self.integrator.step(self.xi, u)
            self.x[:] = self._polar(self.xi.tolist())
            return
        self._u_in[:] = u
        self._eval()
        xf = self._xf.tolist()
        if not all(map(math.isfinite, xf)):
            raise IntegrationError("integration produced NaN/inf in period 0")
        self.xi[:] = self._xf
        self.x[:] = self._polar(xf)
