"""Constrained Gauss-Newton for the lifted simulation-error problem (exact Jacobians).

Decision variables: the fitted parameters ``theta``, the free components of the initial
state and every node and stage state of the Radau steps (:mod:`.collocation`). The problem ::

    min 1/2 ||r(x)||^2    s.t.  G_k(x_k, X_k, x_{k+1}, theta) = 0,  k = 0 .. N-1

has residuals ``r`` that are linear in the node states (weighted tilt and temperature
errors), so its Gauss-Newton Hessian is exact in the states. Each iteration linearises the
constraints and *condenses* them: the step of every node and stage state is an affine
function of the step ``dz`` of ``z = (theta, free x_0)``, computed by a forward recursion over
the steps with batched 14 x 14 solves; ``dz`` then solves a small dense (Levenberg-Marquardt
regularised) least-squares problem. A candidate step is projected back onto the constraints
by Newton iterations on the states alone (parameters held; quadratic convergence from the
linearised step) and accepted if the objective does not increase; otherwise the
Levenberg-Marquardt weight grows a hundredfold (it shrinks tenfold after a success). The stiff
mechanical states make the linearised defects grow quickly along large parameter steps, so
this projection is a better globalisation than an l1 merit line search, whose penalty weight
(the multipliers of the velocity constraints) is huge.
At the solution the same recursion gives the exact sensitivity ``dr/dz`` of the simulated
outputs, i.e. the Jacobian of single-shooting simulation error, used for the covariance.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tcawrist.ident.collocation import N_X, Blocks, OdeEvaluator, blocks

__all__ = ["Problem", "Solution", "solve", "sensitivities"]


@dataclass(frozen=True)
class Problem:
    """The discretised simulation-error problem.

    Attributes
    ----------
    ode
        ODE evaluator.
    U : ndarray (N, 3)
        Power held over each step.
    h : float
        Step length (s).
    meas_nodes : ndarray (n_meas,)
        Node index of every measurement sample.
    y : ndarray (n_meas, 5)
        Measured ``tx, ty, T1, T2, T3`` (NaN where not measured).
    sigma : ndarray (5,)
        Weight ``1/sigma`` of each channel.
    p_of_theta, dp_dtheta
        Model constants and their Jacobian for decision variables ``theta``.
    x0_free : ndarray (7,) of bool
        Free components of the initial state (others are held at their initial guess).
    """

    ode: OdeEvaluator
    U: np.ndarray
    h: float
    meas_nodes: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    p_of_theta: Callable[[np.ndarray], np.ndarray]
    dp_dtheta: Callable[[np.ndarray], np.ndarray]
    x0_free: np.ndarray

    @property
    def channels(self) -> np.ndarray:
        """State index of each measured channel."""
        return np.array([0, 1, 4, 5, 6])

    def mask(self) -> np.ndarray:
        """Where measurements exist, (n_meas, 5)."""
        return np.isfinite(self.y)

    def residuals(self, nodes: np.ndarray, sigma: np.ndarray | None = None) -> np.ndarray:
        """Weighted residuals (predicted - measured) / sigma, flattened over measured entries."""
        s = self.sigma if sigma is None else sigma
        pred = nodes[self.meas_nodes][:, self.channels]
        m = self.mask()
        return ((pred - np.where(m, self.y, 0.0)) / s)[m]

    def raw_errors(self, nodes: np.ndarray) -> np.ndarray:
        """Unweighted errors (n_meas, 5), NaN where not measured."""
        return nodes[self.meas_nodes][:, self.channels] - self.y


@dataclass
class Solution:
    """Result of :func:`solve`.

    Attributes
    ----------
    theta : ndarray
        Fitted decision variables.
    nodes, stages : ndarray
        Fitted state trajectory (integration coordinates).
    iterations : int
    converged : bool
    objective : float
        ``1/2 ||r||^2`` at the solution.
    max_defect : float
        Largest constraint violation at the solution.
    history : list of float
        Objective per iteration.
    """

    theta: np.ndarray
    nodes: np.ndarray
    stages: np.ndarray
    iterations: int
    converged: bool
    objective: float
    max_defect: float
    history: list[float]


def _solve_blocks(b: Blocks, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``M^-1 (-G)``, ``M^-1 [I; I]``, ``M^-1 Gp D`` for all steps."""
    N = b.G.shape[0]
    II = np.tile(np.vstack([np.eye(N_X), np.eye(N_X)]), (N, 1, 1))
    nth = D.shape[1]
    rhs = np.concatenate([-b.G[:, :, None], II, b.Gp @ D], axis=2)
    sol = np.linalg.solve(b.M, rhs)
    return sol[:, :, 0], sol[:, :, 1:1 + N_X], sol[:, :, 1 + N_X:1 + N_X + nth]


def sensitivities(b: Blocks, D: np.ndarray, x0_free: np.ndarray, with_affine: bool = True
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Condensed linearisation: node/stage steps as affine functions of ``dz``.

    Parameters
    ----------
    b
        Constraint blocks at the current point.
    D
        ``dp/dtheta`` (n_p, n_theta) of the parameters to differentiate by.
    x0_free
        Free initial-state components.
    with_affine
        Also propagate the constraint defects (the constant part).

    Returns
    -------
    a_nodes (N+1, 7), S_nodes (N+1, 7, nz), a_stages (N, 7), S_stages (N, 7, nz)
        With ``nz = n_theta + sum(x0_free)`` and ``dz = (dtheta, dx0_free)``.
    """
    N = b.G.shape[0]
    nth = D.shape[1]
    free = np.flatnonzero(x0_free)
    nz = nth + free.size
    mg, mii, mq = _solve_blocks(b, D)
    a_n = np.zeros((N + 1, N_X))
    S_n = np.zeros((N + 1, N_X, nz))
    a_s = np.zeros((N, N_X))
    S_s = np.zeros((N, N_X, nz))
    S_n[0, free, nth + np.arange(free.size)] = 1.0
    for k in range(N):
        S_k = S_n[k]
        lin = mii[k] @ S_k
        lin[:, :nth] -= mq[k]
        if with_affine:
            aff = mg[k] + mii[k] @ a_n[k]
            a_s[k], a_n[k + 1] = aff[:N_X], aff[N_X:]
        S_s[k], S_n[k + 1] = lin[:N_X], lin[N_X:]
    return a_n, S_n, a_s, S_s


def _project(prob: Problem, nodes: np.ndarray, stages: np.ndarray, theta: np.ndarray,
             tol: float, max_iter: int = 12) -> tuple[np.ndarray, np.ndarray, Blocks, bool]:
    """Newton on the constraints alone (parameters held): restores ``G = 0``."""
    p = prob.p_of_theta(theta)
    D0 = np.zeros((p.size, 0))
    no_x0 = np.zeros(N_X, dtype=bool)
    b = blocks(prob.ode, nodes, stages, prob.U, p, prob.h)
    for _ in range(max_iter):
        g = float(np.max(np.abs(b.G)))
        if not np.isfinite(g):
            return nodes, stages, b, False
        if g < tol:
            return nodes, stages, b, True
        a_n, _, a_s, _ = sensitivities(b, D0, no_x0)
        nodes, stages = nodes + a_n, stages + a_s
        b = blocks(prob.ode, nodes, stages, prob.U, p, prob.h)
    return nodes, stages, b, bool(np.max(np.abs(b.G)) < tol)


def solve(prob: Problem, theta0: np.ndarray, nodes0: np.ndarray, stages0: np.ndarray,
          max_iter: int = 50, tol: float = 1e-9, mu: float = 1e-10,
          max_log_step: float = 0.7,
          on_iteration: Callable[[int], None] | None = None) -> Solution:
    """Solve the lifted simulation-error problem by constrained Gauss-Newton.

    Parameters
    ----------
    prob
        The problem.
    theta0, nodes0, stages0
        Initial guess (parameters; node and stage states, integration coordinates).
    max_iter
        Iteration limit.
    tol
        Tolerance of the constraint projection (largest defect, state units); convergence
        when the step of ``theta`` is below ``100 tol`` or the relative decrease of the
        objective below ``1e-3 tol``.
    mu
        Smallest Levenberg-Marquardt weight, relative to the largest diagonal entry of
        ``J^T J``.
    max_log_step
        Largest change of a decision variable per iteration (a trust region; 0.7 = x2).
    on_iteration
        Called with the iteration count after every iteration, and with ``max_iter`` at
        the end.
    """
    theta = np.array(theta0, dtype=float)
    nth = theta.size
    nodes, stages, b, ok = _project(prob, np.array(nodes0, float), np.array(stages0, float),
                                    theta, tol)
    if not ok:
        raise FloatingPointError("the model cannot be simulated over the log with the start "
                                 "parameters (Newton on the Radau steps failed)")
    obj = _objective(prob, nodes)
    history = [obj]
    converged = False
    it = 0
    m = prob.mask()
    lm = mu
    for it in range(1, max_iter + 1):  # noqa: B007 - `it` is reported
        D = prob.dp_dtheta(theta)
        a_n, S_n, a_s, S_s = sensitivities(b, D, prob.x0_free)
        w = (1.0 / prob.sigma)[None, :, None]
        r0 = prob.residuals(nodes + a_n)
        J = (S_n[prob.meas_nodes][:, prob.channels, :] * w)[m]
        H = J.T @ J
        g = J.T @ r0
        diag = max(1.0, float(np.max(np.diag(H))))
        # decrease of the objective the Gauss-Newton model predicts for a full step
        dz_gn = np.linalg.lstsq(J, -r0, rcond=None)[0]
        predicted = -float(g @ dz_gn) - 0.5 * float(dz_gn @ H @ dz_gn)
        if predicted <= 1e-3 * tol * max(obj, 1e-300):
            converged = True  # stationary: nothing left to gain
            break
        accepted = False
        for _ in range(20):
            Hl = H.copy()
            Hl[np.diag_indices_from(Hl)] += lm * diag
            dz = np.linalg.solve(Hl, -g)
            big = float(np.max(np.abs(dz[:nth]))) if nth else 0.0
            alpha = min(1.0, max_log_step / big) if big > 0 else 1.0
            cand_n = nodes + alpha * (a_n + S_n @ dz)
            cand_s = stages + alpha * (a_s + S_s @ dz)
            cand_t = theta + alpha * dz[:nth]
            cand_n, cand_s, cand_b, ok = _project(prob, cand_n, cand_s, cand_t, tol)
            obj_new = _objective(prob, cand_n) if ok else np.inf
            if ok and obj_new <= obj * (1 + 1e-12):
                accepted = True
                break
            lm = max(100.0 * lm, 1e-8)
        if not accepted:
            break
        lm = max(mu, lm / 10.0)
        step = float(np.max(np.abs(cand_t - theta))) if nth else 0.0
        nodes, stages, theta, b = cand_n, cand_s, cand_t, cand_b
        rel = (obj - obj_new) / max(obj_new, 1e-300)
        obj = obj_new
        history.append(obj)
        if on_iteration is not None:
            on_iteration(it)
        if step < 100 * tol or rel < 1e-3 * tol:
            converged = True
            break
    if on_iteration is not None:
        on_iteration(max_iter)
    return Solution(theta=theta, nodes=nodes, stages=stages, iterations=it,
                    converged=converged, objective=obj,
                    max_defect=float(np.max(np.abs(b.G))), history=history)


def _objective(prob: Problem, nodes: np.ndarray) -> float:
    r = prob.residuals(nodes)
    return 0.5 * float(r @ r)
