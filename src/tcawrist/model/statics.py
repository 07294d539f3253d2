"""Static equilibrium of the wrist: the pose its temperatures hold, with sensitivities.

The mechanics settle in ~0.1 s, the temperatures in tens of seconds, so over a control
grid of seconds the pose is the static equilibrium of the three temperatures. At rest
the Lagrangian's kinetic terms vanish and the TCA damping does no work, so the
equilibrium is a stationary point of the potential ``V(q, T) = spring + gravity`` of the
one symbolic model (:mod:`tcawrist.model.lagrangian`). This module is the one place it
is solved:

* :func:`static_function` — Newton iterations on ``grad V = 0`` unrolled in CasADi from
  the straight wrist (differentiable, compiled), with the top view
  ``z = theta (cos phi, sin phi)`` and its exact Jacobian ``dz/dT`` by the
  implicit-function theorem: the NMPC's prediction model and the EKF's measurement map;
* :class:`StaticSolver` — the same equilibrium polished to convergence (``|step| < 1e-13``),
  for references, reach checks and the settled rest state of a plant.

The temperature-dependent convection of the twin (``kappa``) and joint friction do not
change the equilibrium (both vanish at rest).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from tcawrist.model.compiled import BufferedFunction, compile_functions
from tcawrist.model.lagrangian import Coords
from tcawrist.model.wrist import Variant, WristModel, symbolic

__all__ = ["static_function", "static_symbolic", "top_view_from_tilt", "asin_ratio",
           "check_model", "StaticSolver", "static_pose", "settled_rest_state",
           "NEWTON_ITERATIONS"]

#: Newton iterations of the compiled static equilibrium (from the straight wrist).
NEWTON_ITERATIONS = 3


def asin_ratio(rho2: ca.SX | np.ndarray) -> ca.SX | np.ndarray:
    """``asin(rho) / rho`` as a series in ``rho^2`` (relative error < 4e-4 for rho < 0.7).

    The wrist bends at most a few tens of degrees (``rho = sin(theta/2) < 0.3``), where
    the truncation error is below 1e-8.
    """
    c = (1.0, 1 / 6, 3 / 40, 5 / 112, 35 / 1152, 63 / 2816)
    out = c[-1]
    for ci in reversed(c[:-1]):
        out = ci + rho2 * out
    return out


def top_view_from_tilt(tilt: ca.SX) -> ca.SX:
    """Top-view point ``theta (cos phi, sin phi)`` (rad) of the tilt ``(tx, ty)``."""
    rho2 = tilt[0] ** 2 + tilt[1] ** 2
    return 2 * asin_ratio(rho2) * tilt


def _potential(T: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Symbolic tilt ``q`` and potential ``V(q, T; p) = spring + gravity`` (J)."""
    s = symbolic(Variant())
    e = s.expr
    q = ca.SX.sym("q", 2)
    V = ca.substitute(e.spring + e.gravity, ca.vertcat(e.q, e.T, s.pvec), ca.vertcat(q, T, p))
    return q, V


def _static_expr(T: ca.SX, p: ca.SX, iterations: int = NEWTON_ITERATIONS
                 ) -> tuple[ca.SX, ca.SX]:
    """Static-equilibrium tilt at temperatures ``T`` and its derivative ``d tilt / dT``.

    At rest the Lagrangian's kinetic terms vanish and the TCA damping does no work, so
    the equilibrium is a stationary point of the potential ``V = spring + gravity``
    (Eq. 2's tension is the gradient of the spring energy). Newton's method on
    ``grad V = 0`` with the exact Hessian, from the straight wrist, converges in 3
    iterations to 1e-12 for any temperatures up to T_max (the springs dominate gravity:
    their stiffness is ~35x the gravitational one). The derivative follows from the
    implicit-function theorem at the last iterate, not by differentiating the iterations.
    """
    q, V = _potential(T, p)
    g = ca.gradient(V, q)
    H = ca.hessian(V, q)[0]
    newton = ca.Function("newton", [q, T, p], [q - ca.solve(H, g)])
    sens = ca.Function("sens", [q, T, p], [-ca.solve(H, ca.jacobian(g, T))])
    qk = ca.SX.zeros(2)
    for _ in range(iterations):
        qk = newton(qk, T, p)
    return qk, sens(qk, T, p)


@cache
def static_symbolic() -> ca.Function:
    """Symbolic (SX) ``nmpc_static(T, p) -> (tilt, z, dz/dT)``, not compiled."""
    T, p = ca.SX.sym("T", 3), ca.SX.sym("p", symbolic(Variant()).pvec.numel())
    tilt, dtilt = _static_expr(T, p)
    t = ca.SX.sym("t", 2)
    zt = top_view_from_tilt(t)
    dz = ca.substitute(ca.jacobian(zt, t), t, tilt) @ dtilt
    z = ca.substitute(zt, t, tilt)
    return ca.Function("nmpc_static", [T, p], [tilt, z, dz],
                       ["T", "p"], ["tilt", "z", "dz_dT"], {"cse": True})


@cache
def static_function(stages: int = 1) -> ca.Function:
    """Compiled static map of ``stages`` temperature triples at once.

    ``(T[3 x stages], p) -> (tilt[2 x stages], z[2 x stages], dz/dT[2 x 3 stages])``
    with ``z`` the top view (rad); block ``k`` of ``dz/dT`` is stage ``k``'s 2x3 Jacobian.
    The generated C code loops over the stages calling the single-stage function
    (~0.8 µs per stage); one library per number of stages, compiled in < 1 s and cached.
    """
    f = static_symbolic()
    if stages > 1:
        T = ca.MX.sym("T", 3, stages)
        p = ca.MX.sym("p", f.size1_in(1))
        outs = f.map(stages, [False, True], [False, False, False], {})(T, p)
        f = ca.Function(f"nmpc_static{stages}", [T, p], list(outs),
                        ["T", "p"], ["tilt", "z", "dz_dT"])
    return compile_functions(f"tcawrist_{f.name()}", [f], flags=("-O2",))[f.name()]


def check_model(model: WristModel) -> None:
    """Raise if ``model`` is not a variant the NMPC's static map is built from."""
    if model.coords is not Coords.TILT:
        raise ValueError(
            "NMPC: the prediction model is built from the derived (tilt-coordinate) wrist "
            f"model; {model!r} is a printed ('paper' links/plate) variant")


@cache
def _newton_step() -> ca.Function:
    T, p = ca.SX.sym("T", 3), ca.SX.sym("p", symbolic(Variant()).pvec.numel())
    q, V = _potential(T, p)
    g = ca.gradient(V, q)
    H = ca.hessian(V, q)[0]
    f = ca.Function("static_newton", [q, T, p], [q - ca.solve(H, g)], {"cse": True})
    return compile_functions("tcawrist_static_newton", [f], flags=("-O2",))[f.name()]


class StaticSolver:
    """Static equilibrium of a (derived-variant) model, solved to convergence.

    Parameters
    ----------
    model
        A :class:`~tcawrist.model.WristModel` in tilt coordinates.
    """

    def __init__(self, model: WristModel) -> None:
        check_model(model)
        self.model = model
        self._p = np.asarray(model.p, float)
        self._f = BufferedFunction(static_function(1))
        self._newton = BufferedFunction(_newton_step())

    def tilt(self, temperatures: Any, max_iter: int = 30) -> np.ndarray:
        """Tilt ``(tx, ty)`` of the equilibrium at temperatures ``(T1, T2, T3)`` (°C)."""
        T = np.asarray(temperatures, float).reshape(3)
        q = self._f(T, self._p)[0].ravel().copy()
        for _ in range(max_iter):
            qn = self._newton(q, T, self._p)[0].ravel().copy()
            step = float(np.max(np.abs(qn - q)))
            q = qn
            if step < 1e-13:
                break
        else:
            if not step < 1e-9:
                raise RuntimeError(f"static equilibrium: Newton did not converge at T = "
                                   f"{T.tolist()} °C (last step {step:.1e})")
        if not np.all(np.isfinite(q)) or float(np.hypot(*q)) >= 1.0:
            raise RuntimeError(f"static equilibrium: no pose at T = {T.tolist()} °C")
        return q

    def top_view(self, temperatures: Any) -> tuple[np.ndarray, np.ndarray]:
        """Top view (rad) of the compiled map and its Jacobian ``dz/dT`` (2 x 3)."""
        _, z, dz = self._f(np.asarray(temperatures, float), self._p)
        return z.ravel().copy(), dz.copy()

    def pose(self, temperatures: Any) -> tuple[float, float]:
        """``(theta, phi)`` (rad) of the equilibrium; ``phi = 0`` when straight."""
        tx, ty = self.tilt(temperatures)
        theta = 2 * math.asin(min(1.0, math.hypot(tx, ty)))
        if theta < 1e-9:
            return 0.0, 0.0
        return theta, math.atan2(ty, tx) % (2 * math.pi)


def static_pose(model: WristModel, temperatures: Any) -> np.ndarray:
    """Tilt ``(tx, ty)`` of the static equilibrium at temperatures (°C) (see StaticSolver)."""
    return StaticSolver(model).tilt(temperatures)


def settled_rest_state(model: WristModel) -> np.ndarray:
    """Polar state at rest at the static equilibrium with every TCA at ambient temperature.

    The nominal wrist is straight there; a twin with per-TCA stiffness spread is not
    (the ``twin`` preset rests at about 0.7°), and a run started straight would begin with
    that swing. A real rig sits at this state before a run.
    """
    t_amb = model.params.environment.ambient_C
    theta, phi = StaticSolver(model).pose([t_amb] * 3)
    return model.rest_state(theta, phi)
