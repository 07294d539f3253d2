"""The NMPC's prediction model: exact linear thermal dynamics + quasi-static mechanics.

The wrist has two time scales: a lightly damped ~7 Hz mechanical mode and the ~35 s
thermal one (``C_th / lambda``). Over a prediction grid of seconds the mechanics are in
equilibrium: the pose is the static equilibrium of the three temperatures. So the
prediction model has only the three temperatures as states,

* ``C_th dT/dt = P - lambda (T - T_amb)`` (Eq. 1), linear and discretised *exactly* for a
  zero-order-hold input over a step ``h``: ``T+ = T_amb + a (T - T_amb) + b P`` with
  ``a = exp(-lambda h / C_th)``, ``b = (1 - a) / lambda``;
* the tilt ``(tx, ty)`` is the root of the full Lagrangian model's acceleration at zero
  velocity, ``qddot(q, 0, T) = 0``, found by Newton iterations unrolled in CasADi (so that
  they are differentiable and compiled); the straight wrist ``q = 0`` is the first guess;
* the tracked output is the top-view point ``z = theta (cos phi, sin phi)``, computed from
  the tilt as ``z = 2 asin(rho)/rho (tx, ty)`` with ``rho = |(tx, ty)|``, using a series
  of ``asin(rho)/rho`` in ``rho^2`` (no 0/0 at ``theta = 0``, no wrap at ``phi = 0``).

The temperature-dependent convection of the twin (``kappa``) is not part of this model
(it is zero in the nominal ``paper`` set): the conductance at ambient is used.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from tcawrist.model.compiled import compile_functions
from tcawrist.model.lagrangian import Coords, constants
from tcawrist.model.wrist import Variant, WristModel, symbolic

__all__ = ["ThermalModel", "static_function", "static_symbolic", "top_view_from_tilt",
           "asin_ratio", "check_model", "BufferedFunction", "NEWTON_ITERATIONS"]

#: Newton iterations of the static equilibrium (from the straight wrist).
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


@dataclass(frozen=True)
class ThermalModel:
    """Exact ZOH discretisation of Eq. (1) for one step ``h``.

    Attributes
    ----------
    a, b : ndarray
        ``T+ - T_amb = a (T - T_amb) + b P`` per TCA (b in K/W).
    ambient : float
        Ambient temperature (°C).
    h : float
        Step (s).
    """

    a: np.ndarray
    b: np.ndarray
    ambient: float
    h: float

    @classmethod
    def from_model(cls, model: WristModel, h: float) -> ThermalModel:
        """Discretise the thermal part of ``model`` for a step ``h`` (s)."""
        k = constants(model.params)
        lam, cth = np.asarray(k["lam"], float), np.asarray(k["C_th"], float)
        a = np.exp(-lam * h / cth)
        return cls(a=a, b=(1 - a) / lam, ambient=float(k["T_amb"]), h=float(h))

    def step(self, T: np.ndarray, P: np.ndarray) -> np.ndarray:
        """Temperatures (°C) one step later under powers ``P`` (W) held for ``h``."""
        return self.ambient + self.a * (np.asarray(T, float) - self.ambient) + self.b * P

    def step_sym(self, T: ca.SX, P: ca.SX) -> ca.SX:
        """:meth:`step` on CasADi symbols."""
        return self.ambient + ca.DM(self.a) * (T - self.ambient) + ca.DM(self.b) * P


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


class BufferedFunction:
    """Calls a CasADi function through preallocated numpy buffers (no conversions).

    CasADi's Python call converts every argument and result (~20 µs each call); this
    binds the inputs and outputs to fixed arrays once, so a call costs the evaluation
    plus ~1 µs.

    Parameters
    ----------
    f
        The function (dense inputs and outputs).
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self.inputs = [np.zeros(f.sparsity_in(i).shape, order="F") for i in range(f.n_in())]
        self.outputs = [np.zeros(f.sparsity_out(i).shape, order="F")
                        for i in range(f.n_out())]
        self._buf, self._eval = f.buffer()
        # views of the arrays above (never copies: they share the arrays' memory); empty
        # arguments stay unset (CasADi reads NULL as zeros)
        self._views = [a.reshape(-1, order="F") for a in self.inputs + self.outputs]
        for i, v in enumerate(self._views[:len(self.inputs)]):
            if v.size:
                self._buf.set_arg(i, memoryview(v))
        for i, v in enumerate(self._views[len(self.inputs):]):
            if v.size:
                self._buf.set_res(i, memoryview(v))
        #: evaluate with the current contents of ``inputs`` (no copies)
        self.evaluate = self._eval

    def stats(self) -> dict:
        """Statistics of the last evaluation (solvers: ``success``, ``iter_count``...)."""
        return self._buf.stats()

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        """Evaluate; returns the (reused) output arrays: copy them to keep them."""
        for dst, src in zip(self.inputs, args, strict=True):
            dst[...] = np.reshape(src, dst.shape, order="F")
        self._eval()
        return self.outputs
