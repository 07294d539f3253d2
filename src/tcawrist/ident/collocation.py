"""Lifted implicit discretisation of the wrist ODE on a log's sample grid (Radau IIA, 2 stages).

Every sample period is split into ``m`` steps of length ``h``; each step is one 2-stage
Radau IIA step (order 3, L-stable), written as equality constraints between the node state
``x_k``, the stage state ``X_k`` (at ``t_k + h/3``) and the next node ``x_{k+1}``::

    X_k     - x_k - h (5/12 f(X_k) - 1/12 f(x_{k+1})) = 0
    x_{k+1} - x_k - h (3/4  f(X_k) + 1/4  f(x_{k+1})) = 0

with the power of the sample held (zero-order hold). The node and stage states are decision
variables (multiple shooting on the sample grid, every shooting interval one implicit step),
so an identification never integrates the ~7 Hz lightly damped mechanical mode explicitly:
the L-stable step is stable for any ``h`` and exact to third order on the slow
(thermal, quasi-static) motion that a 10 Hz log resolves. The ODE and its exact Jacobians
with respect to the state and the model constants come from the model's compiled library.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from tcawrist.model.wrist import WristModel

__all__ = ["RADAU_A", "RADAU_C", "Blocks", "OdeEvaluator", "blocks"]

#: Butcher matrix and nodes of the 2-stage Radau IIA method.
RADAU_A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])
RADAU_C = np.array([1.0 / 3.0, 1.0])
N_X = 7


@cache
def _mapped(dae: ca.Function, n_p: int, n: int) -> ca.Function:
    """``(X[7 x n], U[3 x n], p) -> (f, df/dx, df/dp)`` at n points (compiled pieces)."""
    jac = dae.jacobian()
    X, U, P = ca.MX.sym("x", N_X), ca.MX.sym("u", 3), ca.MX.sym("p", n_p)
    t, z = ca.MX(0), ca.MX(0, 1)
    ode = dae(t, X, z, P, U)[0]
    empty = [ca.MX(0, 1)] * (jac.n_in() - 6)
    out = jac(t, X, z, P, U, ode, *empty)
    names = jac.name_out()
    jx, jp = out[names.index("jac_ode_x")], out[names.index("jac_ode_p")]
    one = ca.Function("ident_ode", [X, U, P], [ode, ca.densify(jx), ca.densify(jp)])
    return one.map(n)


class OdeEvaluator:
    """Evaluates the model ODE and its Jacobians at many points in one call.

    Parameters
    ----------
    model
        Any :class:`~tcawrist.model.WristModel` of the variant to identify (its constants are
        not used: ``p`` is an argument).
    """

    def __init__(self, model: WristModel) -> None:
        self.dae = model.dae
        self.n_p = model.p.size

    def __call__(self, X: np.ndarray, U: np.ndarray, p: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``f (n, 7)``, ``df/dx (n, 7, 7)``, ``df/dp (n, 7, n_p)`` at states ``X (n, 7)``."""
        n = X.shape[0]
        f, jx, jp = _mapped(self.dae, self.n_p, n)(X.T, U.T, p)
        f = np.asarray(f).T
        jx = np.asarray(jx).reshape(N_X, n, N_X).transpose(1, 0, 2)
        jp = np.asarray(jp).reshape(N_X, n, self.n_p).transpose(1, 0, 2)
        return f, jx, jp


@dataclass(frozen=True)
class Blocks:
    """Constraint values and Jacobian blocks of all steps.

    Attributes
    ----------
    G : ndarray (N, 14)
        Constraint values (stage row block, then next-node row block).
    M : ndarray (N, 14, 14)
        ``dG_k / d(X_k, x_{k+1})``.
    Gp : ndarray (N, 14, n_p)
        ``dG_k / dp``.

    ``dG_k / dx_k`` is ``-[I; I]`` for every step.
    """

    G: np.ndarray
    M: np.ndarray
    Gp: np.ndarray


def blocks(ode: OdeEvaluator, nodes: np.ndarray, stages: np.ndarray, U: np.ndarray,
           p: np.ndarray, h: float) -> Blocks:
    """Constraints and Jacobians of the Radau steps.

    Parameters
    ----------
    ode
        The evaluator.
    nodes
        Node states ``x_0 .. x_N`` (N + 1, 7), integration (tilt) coordinates.
    stages
        Stage states ``X_0 .. X_{N-1}`` (N, 7).
    U
        Power held over each step (N, 3).
    p
        Model constants.
    h
        Step length (s).
    """
    N = stages.shape[0]
    pts = np.vstack([stages, nodes[1:]])
    f, fx, fp = ode(pts, np.vstack([U, U]), p)
    f1, f2 = f[:N], f[N:]
    A1, A2 = fx[:N], fx[N:]
    B1, B2 = fp[:N], fp[N:]
    a = RADAU_A
    x0 = nodes[:-1]
    G = np.concatenate([stages - x0 - h * (a[0, 0] * f1 + a[0, 1] * f2),
                        nodes[1:] - x0 - h * (a[1, 0] * f1 + a[1, 1] * f2)], axis=1)
    M = np.zeros((N, 2 * N_X, 2 * N_X))
    eye = np.eye(N_X)
    M[:, :N_X, :N_X] = eye - h * a[0, 0] * A1
    M[:, :N_X, N_X:] = -h * a[0, 1] * A2
    M[:, N_X:, :N_X] = -h * a[1, 0] * A1
    M[:, N_X:, N_X:] = eye - h * a[1, 1] * A2
    Gp = -h * np.concatenate([a[0, 0] * B1 + a[0, 1] * B2, a[1, 0] * B1 + a[1, 1] * B2], axis=1)
    return Blocks(G=G, M=M, Gp=Gp)
