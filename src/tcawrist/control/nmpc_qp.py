"""Dense QP of one SQP iteration, solved through CasADi's conic interface.

``min 1/2 x' H x + g' x  s.t.  lbx <= x <= ubx,  A x <= ub_a``, all dense. The default
solver is DAQP (a dual active-set method for small dense QPs, compiled C); qpOASES
(dense) is the alternative (on this problem both take ~60 µs; CasADi's ``qrqp`` takes
~12 ms, OSQP ~4 ms). The solver is called through preallocated buffers (CasADi's
ordinary Python call would spend ~0.5 ms converting the matrices). A solver that reports
failure, or returns non-finite numbers, raises :class:`QpError`; the controller turns
that into a fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from tcawrist.control.nmpc_config import QpSolver
from tcawrist.control.nmpc_model import BufferedFunction

__all__ = ["DenseQp", "QpError", "QpResult"]


class QpError(RuntimeError):
    """The QP solver failed (infeasible, iteration limit, numerical trouble)."""


@dataclass(frozen=True)
class QpResult:
    """Solution of one QP; ``iterations`` is -1 where the solver does not report it."""

    x: np.ndarray
    iterations: int


class DenseQp:
    """A dense QP of fixed size, solver created once.

    Parameters
    ----------
    n, m
        Number of variables and of general (``A x <= ub``) constraints.
    solver
        Which solver.
    """

    def __init__(self, n: int, m: int, solver: QpSolver = QpSolver.DAQP) -> None:
        self.n, self.m, self.solver = n, m, QpSolver(solver)
        opts: dict = {"error_on_fail": False}
        if self.solver is QpSolver.QPOASES:
            opts.update({"printLevel": "none", "sparse": False, "hessian_type": "posdef"})
        self._f = ca.conic("nmpc_qp", self.solver.value,
                           {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}, opts)
        self._call = BufferedFunction(self._f)
        names = self._f.name_in()
        self._i = {k: names.index(k) for k in ("h", "g", "a", "uba", "lba", "lbx", "ubx",
                                               "x0")}
        self._call.inputs[self._i["lba"]][...] = -np.inf

    def set_constant(self, A: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> None:
        """Store the parts that do not change between solves (constraint matrix, bounds)."""
        ins, i = self._call.inputs, self._i
        for key, val in (("a", A), ("lbx", lbx), ("ubx", ubx)):
            ins[i[key]][...] = np.reshape(val, ins[i[key]].shape)
        self._constant = True

    def solve(self, H: np.ndarray, g: np.ndarray, A: np.ndarray | None, ub_a: np.ndarray,
              lbx: np.ndarray | None, ubx: np.ndarray | None, x0: np.ndarray) -> QpResult:
        """Solve; raise :class:`QpError` on failure.

        ``A``, ``lbx``, ``ubx`` may be None after :meth:`set_constant`.
        """
        ins, i = self._call.inputs, self._i
        if A is not None or lbx is not None or ubx is not None:
            if A is None or lbx is None or ubx is None:
                raise ValueError("DenseQp.solve: give all of A, lbx, ubx, or none")
            self.set_constant(A, lbx, ubx)
        elif not getattr(self, "_constant", False):
            raise ValueError("DenseQp.solve: A, lbx, ubx missing (call set_constant first)")
        ins[i["h"]][...] = H
        ins[i["g"]][:, 0] = g
        ins[i["uba"]][:, 0] = ub_a
        ins[i["x0"]][:, 0] = x0
        try:
            self._call.evaluate()
        except RuntimeError as exc:  # solver plugins may raise instead of reporting
            raise QpError(f"{self.solver.value}: {exc}") from None
        stats = self._call.stats()
        x = self._call.outputs[0][:, 0].copy()
        if not stats.get("success", False) or not np.all(np.isfinite(x)):
            raise QpError(f"{self.solver.value}: {stats.get('return_status', 'failed')}")
        return QpResult(x=x, iterations=int(stats.get("iter_count", -1)))
