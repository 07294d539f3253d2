"""`ArmModel`: the numeric face of the arm's symbolic model (:mod:`.arm_lagrangian`).

State ``x = [q (2N), dq (2N), T (3N)]``: each module's tilt coordinates ``(tx, ty)`` and
their rates, stacked base to tip, then the TCA temperatures (°C), module-major. Inputs
``u`` are the 3N channel powers (W), module-major. Module poses ``(theta_i, phi_i)`` are
relative to the module's own base plate, exactly as for the wrist. Positions are in the
arm's base frame: z along the straight arm, x and y as the wrist's (TCA 1 at 90°).

Every compiled function takes the constant vector ``p`` as an input, so one compiled
library serves every parameter set with the same N and link model.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from enum import StrEnum
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from tcawrist.arm_params import ArmParams
from tcawrist.model import kinematics as kin
from tcawrist.model.arm_lagrangian import (
    ArmExpressions,
    Formulation,
    LinkModel,
    arm_param_vector,
    build_arm,
    symbolic_arm_constants,
)
from tcawrist.model.compiled import compile_functions
from tcawrist.model.errors import IntegrationError

__all__ = ["ArmIntegrator", "ArmModel", "IntegrationError", "Method", "StaticsError",
           "build_timing", "symbolic_arm"]


class StaticsError(RuntimeError):
    """No stable static equilibrium was found."""


class Method(StrEnum):
    """Integration method of :class:`ArmIntegrator`."""

    ADAPTIVE = "adaptive"  #: CVODES (BDF, adaptive step): the reference
    RK4 = "rk4"  #: classic fixed-step Runge-Kutta, ``substeps`` per period


@dataclass(frozen=True)
class _Symbolic:
    expr: ArmExpressions
    pvec: ca.SX


@cache
def symbolic_arm(n_modules: int, links: LinkModel = LinkModel.ROD,
                 formulation: Formulation = Formulation.PROJECTED) -> _Symbolic:
    """The symbolic arm of N modules with all constants symbolic (cached)."""
    ks, glob, pvec = symbolic_arm_constants(n_modules)
    return _Symbolic(build_arm(ks, glob, links, formulation), pvec)


def _make_functions(n: int, links: LinkModel, formulation: Formulation) -> list[ca.Function]:
    """The model's CasADi functions; the RK4 step and the DAE call the ODE (not inlined)."""
    s = symbolic_arm(n, links, formulation)
    e, p = s.expr, s.pvec
    opts = {"cse": True}
    tag = _tag(n, links, formulation)
    ode = ca.Function(f"{tag}_ode", [e.x, e.u, p], [e.xdot], ["x", "u", "p"], ["xdot"], opts)
    X, U, P, H = (ca.MX.sym("x", e.x.numel()), ca.MX.sym("u", e.u.numel()),
                  ca.MX.sym("p", p.numel()), ca.MX.sym("h"))
    k1 = ode(X, U, P)
    k2 = ode(X + H / 2 * k1, U, P)
    k3 = ode(X + H / 2 * k2, U, P)
    k4 = ode(X + H * k3, U, P)
    rk4 = ca.Function(f"{tag}_rk4", [X, U, P, H], [X + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4)],
                      ["x", "u", "p", "h"], ["xf"])
    aux = ca.Function(f"{tag}_aux", [e.x, p],
                      [e.mass, e.kinetic, e.gravity, e.spring, e.lengths, e.tension],
                      ["x", "p"], ["M", "kinetic", "gravity", "spring", "L", "F"], opts)
    frames = ca.Function(f"{tag}_frames", [e.q, p],
                         [ca.horzcat(*e.R), ca.horzcat(*e.p)], ["q", "p"], ["R", "P"], opts)
    V = e.gravity + e.spring
    statics = ca.Function(f"{tag}_statics", [e.q, e.T, p],
                          [e.static_force, ca.jacobian(e.static_force, e.q),
                           ca.jacobian(e.static_force, e.T), V, -ca.gradient(e.gravity, e.q)],
                          ["q", "T", "p"], ["F", "dF_dq", "dF_dT", "V", "Fg"], opts)
    return [ode, rk4, aux, frames, statics]


def _tag(n: int, links: LinkModel, formulation: Formulation) -> str:
    return f"arm{n}_{links.value}_{formulation.value}"


@cache
def _dae(n: int, links: LinkModel, formulation: Formulation) -> ca.Function:
    s = symbolic_arm(n, links, formulation)
    e = s.expr
    t, z = ca.SX.sym("t"), ca.SX(0, 1)
    outs = [e.xdot] + [z] * (len(ca.dyn_out()) - 1)
    return ca.Function(f"{_tag(n, links, formulation)}_dae", [t, e.x, ca.SX.sym("z", 0),
                       s.pvec, e.u], outs, ca.dyn_in(), ca.dyn_out(), {"cse": True})


@cache
def _functions(n: int, links: LinkModel, formulation: Formulation) -> dict[str, ca.Function]:
    return compile_functions(f"tcawrist_{_tag(n, links, formulation)}",
                             _make_functions(n, links, formulation), flags=("-O1",))


def build_timing(n_modules: int, links: LinkModel | str = LinkModel.ROD,
                 formulation: Formulation | str = Formulation.PROJECTED) -> dict[str, float]:
    """Seconds to build the symbolic model and to create its CasADi functions (no compiling).

    Used by ``benchmarks/arm_model.py``, which times compiling to C separately.
    """
    links, formulation = LinkModel(links), Formulation(formulation)
    symbolic_arm.cache_clear()
    t0 = time.perf_counter()
    symbolic_arm(n_modules, links, formulation)
    t1 = time.perf_counter()
    fns = _make_functions(n_modules, links, formulation)
    t2 = time.perf_counter()
    return {"symbolic_s": t1 - t0, "functions_s": t2 - t1,
            "ode_instructions": float(fns[0].n_instructions())}


class ArmModel:
    """The coupled Lagrangian model of an N-module arm for a parameter set.

    Parameters
    ----------
    params
        The arm (see :func:`tcawrist.arm_params.load_arm`).
    links
        ``"rod"`` (default, the wrist's link model) or ``"lumped"`` (simplified).
    formulation
        ``"projected"`` (default) or ``"lagrange"``: two derivations of the same equations.
    """

    def __init__(self, params: ArmParams, links: LinkModel | str = LinkModel.ROD,
                 formulation: Formulation | str = Formulation.PROJECTED) -> None:
        self.params = params
        self.links, self.formulation = LinkModel(links), Formulation(formulation)
        self.n = params.n_modules
        self.p = np.asarray(arm_param_vector(params), dtype=float)
        self._fn = _functions(self.n, self.links, self.formulation)
        self._tag = _tag(self.n, self.links, self.formulation)
        self.ambient_C = np.repeat([m.wrist.environment.ambient_C for m in params.modules], 3)

    def __repr__(self) -> str:
        return (f"ArmModel({self.params.name!r}, n={self.n}, links={self.links.value!r}, "
                f"formulation={self.formulation.value!r})")

    @property
    def n_x(self) -> int:
        """State size 7N."""
        return 7 * self.n

    @property
    def n_u(self) -> int:
        """Input size 3N."""
        return 3 * self.n

    def _f(self, name: str) -> ca.Function:
        return self._fn[f"{self._tag}_{name}"]

    # ------------------------------------------------------------------ states
    def rest_state(self, theta: Any = None, phi: Any = None) -> np.ndarray:
        """State at rest at module poses (rad, N each; default straight), TCAs at ambient."""
        th = np.zeros(self.n) if theta is None else np.broadcast_to(
            np.asarray(theta, float), (self.n,))
        ph = np.zeros(self.n) if phi is None else np.broadcast_to(
            np.asarray(phi, float), (self.n,))
        tx, ty = kin.tilt_from_pose(th, ph)
        q = np.stack([tx, ty], axis=-1).ravel()
        return np.concatenate([q, np.zeros(2 * self.n), self.ambient_C])

    def split(self, x: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, dq, T)`` of a state (last axis)."""
        x = np.asarray(x, dtype=float)
        n = self.n
        return x[..., :2 * n], x[..., 2 * n:4 * n], x[..., 4 * n:]

    def module_poses(self, x_or_q: Any) -> np.ndarray:
        """``(theta_i, phi_i)`` of every module (rad), shape (..., N, 2)."""
        a = np.asarray(x_or_q, dtype=float)[..., :2 * self.n]
        a = a.reshape(*a.shape[:-1], self.n, 2)
        th, ph = kin.pose_from_tilt(a[..., 0], a[..., 1])
        return np.stack([th, ph], axis=-1)

    def measurement(self, x: Any) -> np.ndarray:
        """Flat ``[theta_1, phi_1, ..., theta_N, phi_N]`` (rad): what the IMUs report."""
        return self.module_poses(x).reshape(*np.shape(x)[:-1], 2 * self.n)

    # ------------------------------------------------------------------ kinematics
    def plate_frames(self, q: Any) -> tuple[np.ndarray, np.ndarray]:
        """End-plate rotations (N, 3, 3) and centres (N, 3, m) in the arm's base frame."""
        R, P = self._f("frames")(np.asarray(q, float)[:2 * self.n], self.p)
        R = np.asarray(R).reshape(3, self.n, 3).transpose(1, 0, 2)
        return R, np.asarray(P).T

    def tip_position(self, q: Any) -> np.ndarray:
        """Centre of the last end plate (m), base frame."""
        return self.plate_frames(q)[1][-1]

    def lengths(self, q: Any) -> np.ndarray:
        """TCA lengths (m), 3N, module-major."""
        x = np.concatenate([np.asarray(q, float)[:2 * self.n], np.zeros(2 * self.n),
                            self.ambient_C])
        return self._aux(x)[4].ravel()

    # ------------------------------------------------------------------ dynamics
    def dynamics(self, x: Any, u: Any) -> np.ndarray:
        """``dx/dt`` (7N) under powers ``u`` (W, 3N)."""
        return np.asarray(self._f("ode")(x, u, self.p)).ravel()

    def _aux(self, x: Any) -> list[np.ndarray]:
        return [np.asarray(v) for v in self._f("aux")(x, self.p)]

    def mass_matrix(self, q: Any) -> np.ndarray:
        """Inertia matrix in the stacked tilt coordinates (2N x 2N, SI)."""
        x = np.concatenate([np.asarray(q, float)[:2 * self.n], np.zeros(2 * self.n),
                            self.ambient_C])
        return self._aux(x)[0]

    def energy(self, x: Any) -> float:
        """Kinetic + gravitational + TCA elastic energy (J), as for the wrist."""
        _, kinetic, grav, spring, _, _ = self._aux(x)
        return float((kinetic + grav + spring).item())

    def tensions(self, x: Any) -> np.ndarray:
        """TCA tensions (N), 3N, Eq. (2)."""
        return self._aux(x)[5].ravel()

    # ------------------------------------------------------------------ statics
    def static_force(self, q: Any, T: Any) -> np.ndarray:
        """``-d(V_gravity + V_TCA)/dq`` (2N): zero at a static equilibrium."""
        return np.asarray(self._f("statics")(q, T, self.p)[0]).ravel()

    def gravity_force(self, q: Any) -> np.ndarray:
        """Generalized gravity force ``-dV_gravity/dq`` (2N) on each module's tilt."""
        return np.asarray(self._f("statics")(q, self.ambient_C, self.p)[4]).ravel()

    def gravity_torques(self, q: Any) -> np.ndarray:
        """Magnitude of the gravity moment each module's TCAs must hold (N m), N entries.

        ``|Q_tilt| / 2 cos(theta/2)``: the generalized gravity force on the module's tilt,
        as a torque about the bending axis (``d tilt / d theta = cos(theta/2) / 2``).
        """
        Q = self.gravity_force(q).reshape(self.n, 2)
        th = self.module_poses(q)[..., 0]
        return 0.5 * np.cos(th / 2) * np.linalg.norm(Q, axis=1)

    def static_equilibrium(self, T: Any, q0: Any = None, tol: float = 1e-11,
                           max_iter: int = 100) -> np.ndarray:
        """Stable static pose ``q`` (2N) under gravity and payload at temperatures ``T``.

        Damped Newton on the potential ``V = V_gravity + V_TCA`` from ``q0`` (default
        straight), with a backtracking line search; the Hessian must be positive definite
        at the result.

        Parameters
        ----------
        T
            TCA temperatures (°C), 3N.
        q0
            Initial guess (2N).
        tol
            Largest residual generalized force accepted (N m per unit tilt).
        max_iter
            Newton iterations allowed.

        Raises
        ------
        StaticsError
            No convergence, or the equilibrium found is not stable.
        """
        T = np.asarray(T, dtype=float)
        if T.shape != (3 * self.n,):
            raise ValueError(f"T must have {3 * self.n} temperatures, got shape {T.shape}")
        q = np.zeros(2 * self.n) if q0 is None else np.array(q0, dtype=float)[:2 * self.n]
        st = self._f("statics")

        def ev(qq: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
            F, J, _, V, _ = st(qq, T, self.p)
            return np.asarray(F).ravel(), np.asarray(J), float(V)

        F, J, V = ev(q)
        for _ in range(max_iter):
            H = -0.5 * (J + J.T)
            ev_min = np.linalg.eigvalsh(H).min()
            if np.abs(F).max() <= tol:
                if ev_min <= 0:
                    raise StaticsError("the equilibrium found is not stable (Hessian of V "
                                       "not positive definite)")
                return q
            if ev_min <= 0:  # away from a saddle: a regularised descent step
                H = H + (1e-9 - ev_min + 1e-3 * abs(ev_min)) * np.eye(len(q))
            step = np.linalg.solve(H, F)
            a = 1.0
            while True:
                qn = q + a * step
                if np.all(np.sum(qn.reshape(-1, 2) ** 2, axis=1) < 1.0):
                    Fn, Jn, Vn = ev(qn)
                    # Armijo on V far away; near the solution V is flat to rounding, so a
                    # step that shrinks the residual is accepted too
                    if np.isfinite(Vn) and (Vn <= V + 1e-4 * a * float(step @ -F)
                                            or np.abs(Fn).max() < 0.5 * np.abs(F).max()):
                        break
                a *= 0.5
                if a < 1e-12:
                    if np.abs(F).max() <= 1e3 * tol:
                        return q  # converged to rounding
                    raise StaticsError("static equilibrium: line search failed "
                                       f"(|F| = {np.abs(F).max():.3g})")
            q, F, J, V = qn, Fn, Jn, Vn
        raise StaticsError(f"static equilibrium: no convergence in {max_iter} iterations "
                           f"(|F| = {np.abs(F).max():.3g})")

    def holding_temperatures(self, q: Any) -> np.ndarray:
        """Least heating that holds the pose ``q`` in static equilibrium (°C, 3N).

        Statics are affine in the temperatures: ``F(q, T) = F(q, T_amb) + B(q) (T - T_amb)``
        with B block-diagonal (2 x 3 per module, rank 2). Per module the solution is unique
        up to a heating common to all three TCAs (its tension change cancels); the one
        returned leaves the least-loaded TCA at ambient.
        """
        q = np.asarray(q, dtype=float)[:2 * self.n]
        F0, _, B, _, _ = self._f("statics")(q, self.ambient_C, self.p)
        F0, B = np.asarray(F0).ravel(), np.asarray(B)
        dT = np.zeros(3 * self.n)
        for i in range(self.n):
            Bi = B[2 * i:2 * i + 2, 3 * i:3 * i + 3]
            d = np.linalg.lstsq(Bi, -F0[2 * i:2 * i + 2], rcond=None)[0]
            null = np.linalg.svd(Bi)[2][-1]
            null = null if null.sum() > 0 else -null  # all entries positive (1/c_j)
            s = np.max(-d / null)
            dT[3 * i:3 * i + 3] = d + s * null
        return self.ambient_C + dT

    # ------------------------------------------------------------------ compiled pieces
    @property
    def dae(self) -> ca.Function:
        """DAE function (CasADi integrator scheme, constants as ``p``), not compiled.

        CasADi's integrators differentiate their DAE when they are created, which a
        compiled library without derivatives cannot offer; the adaptive reference
        therefore runs the symbolic model in CasADi's virtual machine.
        """
        return _dae(self.n, self.links, self.formulation)

    @property
    def rk4_step(self) -> ca.Function:
        """Compiled single RK4 step ``(x, u, p, h) -> x+``."""
        return self._f("rk4")

    @property
    def ode(self) -> ca.Function:
        """Compiled ``(x, u, p) -> xdot``."""
        return self._f("ode")


@cache
def _rk4_run(fn: ca.Function, n_x: int, n_u: int, substeps: int,
             intervals: int) -> ca.Function:
    inner = fn.mapaccum(substeps)
    X, U = ca.MX.sym("x", n_x), ca.MX.sym("u", n_u)
    P, H = ca.MX.sym("p", fn.size1_in(2)), ca.MX.sym("h")
    one = ca.Function("interval", [X, U, P, H], [inner(X, U, P, H)[:, -1]])
    return one if intervals == 1 else one.mapaccum(intervals)


class ArmIntegrator:
    """Integrates an arm model over control periods with piecewise-constant powers.

    Parameters
    ----------
    model
        The arm model (its parameters are fixed at construction).
    dt
        Control period (s).
    method
        ``"adaptive"`` (CVODES, restarted at each period boundary) or ``"rk4"``.
    substeps
        RK4 steps per period (default 40: 2.5 ms at 0.1 s; the arm's fastest mechanical
        mode, about -180 +- 330j 1/s, then has ``|lambda h| = 0.94``; 20 steps would still
        be stable but ten times less accurate in its transients, docs/arm.md).
    rtol, atol
        Tolerances of the adaptive method.
    """

    def __init__(self, model: ArmModel, dt: float = 0.1, method: Method | str = Method.ADAPTIVE,
                 substeps: int = 40, rtol: float = 1e-8, atol: float = 1e-10) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.model, self.dt, self.method = model, float(dt), Method(method)
        self.substeps, self.rtol, self.atol = int(substeps), rtol, atol
        self._grid: dict[int | str, ca.Function] = {}

    def _adaptive(self, n: int) -> ca.Function:
        if n not in self._grid:
            if "one" not in self._grid:
                opts = {"abstol": self.atol, "reltol": self.rtol, "max_num_steps": 100000,
                        "linear_multistep_method": "adams",
                        "nonlinear_solver_iteration": "functional"}  # the arm is not stiff
                F = ca.integrator("F", "cvodes", self.model.dae, 0.0, self.dt, opts)
                X, U = ca.MX.sym("x", self.model.n_x), ca.MX.sym("u", self.model.n_u)
                P = ca.MX.sym("p", self.model.p.size)
                self._grid["one"] = ca.Function("period", [X, U, P], [F(x0=X, u=U, p=P)["xf"]])
            one = self._grid["one"]
            self._grid[n] = one if n == 1 else one.mapaccum(n)
        return self._grid[n]

    def run(self, x0: Any, U: Any) -> np.ndarray:
        """States at the end of each of ``len(U)`` periods, shape (n, 7N).

        Parameters
        ----------
        x0
            Initial state (7N).
        U
            Powers (W), shape (n, 3N); row k is held over period k.
        """
        m = self.model
        U = np.atleast_2d(np.asarray(U, dtype=float))
        if U.shape[1] != m.n_u:
            raise ValueError(f"U must have {m.n_u} columns, got shape {U.shape}")
        n = U.shape[0]
        if n == 0:
            return np.zeros((0, m.n_x))
        x0 = np.asarray(x0, dtype=float)
        if self.method is Method.ADAPTIVE:
            try:
                out = self._adaptive(n)(x0, U.T, m.p)
            except RuntimeError as exc:
                raise IntegrationError(f"adaptive integrator failed in a {n}-period run: "
                                       f"{str(exc)[-200:]}") from None
        else:
            run = _rk4_run(m.rk4_step, m.n_x, m.n_u, self.substeps, n)
            out = run(x0, U.T, m.p, self.dt / self.substeps)
        X = np.asarray(out, dtype=float).T.reshape(n, m.n_x)
        if not np.all(np.isfinite(X)):
            bad = int(np.argmax(~np.all(np.isfinite(X), axis=1)))
            raise IntegrationError(f"integration produced NaN/inf in period {bad}")
        return X

    def step(self, x: Any, u: Any) -> np.ndarray:
        """The state one period later."""
        return self.run(x, np.asarray(u, dtype=float)[None, :])[0]
