"""Zero-order-hold integrators of the compiled wrist model.

* ``adaptive``: SUNDIALS CVODES (variable-order BDF, adaptive step) through CasADi, with
  tolerances ``rtol = 1e-8``, ``atol = 1e-10`` by default: the reference ("truth").
* ``rk4``: classic fixed-step Runge-Kutta with ``substeps`` steps per control period
  (default 20, i.e. 5 ms at 0.1 s: the wrist's mechanical mode is ~7 Hz, so ``omega h``
  is ~0.2, far inside RK4's stability region).

Both integrate in the model's own coordinates (tilt for the default model) and hold the
input constant over each control period.
"""

from __future__ import annotations

from enum import StrEnum
from functools import cache

import casadi as ca
import numpy as np

from tcawrist.model.wrist import WristModel

__all__ = ["Method", "IntervalIntegrator", "IntegrationError"]


class IntegrationError(RuntimeError):
    """The integrator could not advance the state (NaN, stall, step budget exhausted)."""


class Method(StrEnum):
    """Integration method."""

    ADAPTIVE = "adaptive"
    RK4 = "rk4"


@cache
def _rk4_run(fn: ca.Function, substeps: int, intervals: int) -> ca.Function:
    """``(x0, U[3 x intervals], p, h) -> X[7 x intervals]`` of ``substeps`` RK4 steps each."""
    inner = fn.mapaccum(substeps)
    X, U, P, H = (ca.MX.sym("x", 7), ca.MX.sym("u", 3), ca.MX.sym("p", fn.size1_in(2)),
                  ca.MX.sym("h"))
    xs = inner(X, U, P, H)
    one = ca.Function("interval", [X, U, P, H], [xs[:, -1]])
    return one if intervals == 1 else one.mapaccum(intervals)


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
                X, U = ca.MX.sym("x", 7), ca.MX.sym("u", 3)
                P = ca.MX.sym("p", self.model.p.size)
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
            Initial state (model coordinates), shape (7,).
        U
            Inputs (W), shape (n, 3); row k is held over period k.

        Returns
        -------
        ndarray
            Shape (n, 7): the state at the end of each period.
        """
        U = np.atleast_2d(np.asarray(U, dtype=float))
        n = U.shape[0]
        if n == 0:
            return np.zeros((0, 7))
        if self.method is Method.ADAPTIVE:
            try:
                out = self._adaptive(n)(xi0, U.T, self.model.p)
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
            run = _rk4_run(self.model.rk4_step, self.substeps, n)
            out = run(xi0, U.T, self.model.p, self.dt / self.substeps)
        X = np.asarray(out, dtype=float).T.reshape(n, 7)
        if not np.all(np.isfinite(X)):
            bad = int(np.argmax(~np.all(np.isfinite(X), axis=1)))
            raise IntegrationError(f"integration produced NaN/inf in period {bad}")
        return X

    def step(self, xi: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The state one period later."""
        return self.run(xi, np.asarray(u, dtype=float)[None, :])[0]
