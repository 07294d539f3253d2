"""The arm's quasi-static map: module poses and tip from the 3N temperatures, with Jacobians.

The arm's mechanics settle in about a second (its slowest mode is a 4 Hz sway decaying in
~1 s, docs/arm.md), its temperatures in ~20 s: over a prediction grid of a second the
arm is at the static equilibrium of its temperatures under gravity and payload, the
stationary point of ``V = V_gravity + V_TCA`` of the one coupled model
(:mod:`tcawrist.model.arm_lagrangian`, ``static_force = -dV/dq``).

:func:`arm_static_map` is that equilibrium as a compiled CasADi map over ``stages``
temperature vectors at once, for the NMPC's prediction and the EKF's measurement:

* ``k`` Newton iterations on ``static_force(q, T) = 0`` **from a guess** ``q0`` per stage
  (the last prediction at that stage, which moves little between control periods);
  each iteration is one call of a compiled Newton step (``q - J^-1 F``, exact Jacobian);
* at the last iterate, the sensitivities by the implicit-function theorem,
  ``dq/dT = -J^-1 dF/dT``, not by differentiating the iterations;
* the outputs ``y = [tip_x, tip_y, z_1, ..., z_N]``: the tip's top view (m) and each
  module's top view ``z_i = theta_i (cos phi_i, sin phi_i)`` (rad, relative to its base),
  with ``dy/dT``; and the residual ``max |F|`` after the iterations, so that a caller can
  iterate again where the guess was poor.

The unrolled Newton was chosen over CasADi's implicit function (``rootfinder``): both give
the same equilibrium, but the unrolled map is plain generated C with a fixed cost and no
solver object, and from a warm guess two iterations reach rounding (measured in
``benchmarks/arm_nmpc_speed.py``). A cold start (no guess) uses the damped, globally
convergent :meth:`ArmModel.static_equilibrium <tcawrist.model.arm.ArmModel.static_equilibrium>`.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from tcawrist.model.arm import symbolic_arm
from tcawrist.model.arm_lagrangian import Formulation, LinkModel
from tcawrist.model.compiled import compile_functions
from tcawrist.model.statics import top_view_from_tilt

__all__ = ["arm_static_map", "arm_tip_map", "ARM_NEWTON_ITERATIONS", "n_outputs"]

#: Newton iterations per call of the compiled map (from the caller's guess).
ARM_NEWTON_ITERATIONS = 2


def n_outputs(n_modules: int) -> int:
    """Size of ``y``: the tip's top view and every module's (2 + 2N)."""
    return 2 + 2 * n_modules


@cache
def _pieces(n: int, links: LinkModel) -> tuple[ca.Function, ca.Function, ca.Function]:
    s = symbolic_arm(n, links, Formulation.PROJECTED)
    e, p = s.expr, s.pvec
    F = e.static_force
    J = ca.jacobian(F, e.q)
    newton = ca.Function(f"arm{n}_{links.value}_newton", [e.q, e.T, p],
                         [e.q - ca.solve(J, F)], {"cse": True})
    tip_xy = e.tip[:2]
    y = ca.vertcat(tip_xy, *[top_view_from_tilt(e.q[2 * i:2 * i + 2]) for i in range(n)])
    dq_dT = -ca.solve(J, ca.jacobian(F, e.T))
    dy_dT = ca.jacobian(y, e.q) @ dq_dT
    resid = ca.mmax(ca.fabs(F))
    sens = ca.Function(f"arm{n}_{links.value}_sens", [e.q, e.T, p], [y, dy_dT, resid],
                       {"cse": True})
    tip = ca.Function(f"arm{n}_{links.value}_tip", [e.q, p], [e.tip], {"cse": True})
    return newton, sens, tip


def _stage_function(n: int, links: LinkModel, iterations: int) -> ca.Function:
    newton, sens, _ = _pieces(n, links)
    T, q0 = ca.MX.sym("T", 3 * n), ca.MX.sym("q0", 2 * n)
    p = ca.MX.sym("p", newton.size1_in(2))
    q = q0
    for _ in range(iterations):
        q = newton(q, T, p)
    y, dy, r = sens(q, T, p)
    return ca.Function(f"arm{n}_{links.value}_static_k{iterations}", [T, q0, p],
                       [q, y, dy, r], ["T", "q0", "p"], ["q", "y", "dy_dT", "residual"])


@cache
def arm_static_map(n_modules: int, stages: int = 1,
                   iterations: int = ARM_NEWTON_ITERATIONS,
                   links: LinkModel | str = LinkModel.ROD) -> ca.Function:
    """Compiled static map of ``stages`` temperature vectors (see the module docstring).

    ``(T[3N x s], q0[2N x s], p) -> (q[2N x s], y[(2+2N) x s], dy/dT[(2+2N) x 3N s],
    residual[1 x s])``; block ``k`` of ``dy/dT`` is stage ``k``'s Jacobian. ``p`` is the
    arm's constant vector (:attr:`ArmModel.p <tcawrist.model.arm.ArmModel.p>`).
    """
    links = LinkModel(links)
    f = _stage_function(n_modules, links, iterations)
    if stages > 1:
        T = ca.MX.sym("T", 3 * n_modules, stages)
        q0 = ca.MX.sym("q0", 2 * n_modules, stages)
        p = ca.MX.sym("p", f.size1_in(2))
        outs = f.map(stages, [False, False, True], [False] * 4, {})(T, q0, p)
        f = ca.Function(f"{f.name()}_s{stages}", [T, q0, p], list(outs),
                        ["T", "q0", "p"], ["q", "y", "dy_dT", "residual"])
    return compile_functions(f"tcawrist_{f.name()}", [f], flags=("-O1",))[f.name()]


@cache
def arm_tip_map(n_modules: int, stages: int = 1,
                links: LinkModel | str = LinkModel.ROD) -> ca.Function:
    """Compiled tip position of ``stages`` tilt vectors: ``(Q[2N x s], p) -> tip[3 x s]``."""
    links = LinkModel(links)
    _, _, tip = _pieces(n_modules, links)
    f = tip
    if stages > 1:
        Q = ca.MX.sym("Q", 2 * n_modules, stages)
        p = ca.MX.sym("p", tip.size1_in(1))
        f = ca.Function(f"{tip.name()}_s{stages}", [Q, p],
                        [tip.map(stages, [False, True], [False], {})(Q, p)], ["Q", "p"],
                        ["tip"])
    return compile_functions(f"tcawrist_{f.name()}", [f], flags=("-O1",))[f.name()]
