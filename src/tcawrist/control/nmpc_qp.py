"""Dense QP of one SQP iteration.

``min 1/2 x' H x + g' x  s.t.  lbx <= x <= ubx,  A x <= ub_a``, all dense, of a fixed size;
``A``, ``lbx`` and ``ubx`` are set once (:meth:`DenseQp.set_constant`; ``A`` alone may be
replaced with :meth:`DenseQp.set_matrix`), ``H``, ``g`` and ``ub_a`` change every solve.
Backends (:class:`~tcawrist.control.nmpc_config.QpSolver`):

* ``daqp`` (default): the ``daqp`` package's :class:`daqp.Model`, a workspace set up once
  and updated in place, so that each solve refactors only what changed and starts from the
  previous working set (warm start). Two workspaces are kept: one with the bounds only and
  one with the bounds and ``A``. A solve first tries the bounds-only problem (refactoring
  ``H`` costs ~8 µs; forming DAQP's ``A R^-1`` for the 90 rows of the NMPC would cost
  ~20 µs more) and accepts its solution when it satisfies ``A x <= ub_a`` within
  :data:`ACCEPT_TOL`: the full problem's feasible set is a subset of the relaxed one's, so
  a feasible relaxed optimum is the full optimum (the same ``x``). Otherwise, and in the
  next solves while a row of ``A`` stays active, it solves the full problem. A constraint
  matrix that changes every solve (the fan NMPC's linearised guard rows) is replaced in
  place (:meth:`DenseQp.set_matrix`): the bounds-only workspace, which has no ``A``, is
  kept, and the full one is updated (``daqp.Model.update(A=...)``) only when it is next
  needed. With many rows of which few are ever active (``DenseQp(..., rows=K)``: the fan
  NMPC's 90 guard rows, at most a few active), a solve keeps one workspace with ``K``
  slots for rows of ``A`` instead: the rows active at the last solution stay in their
  slots, the rows the solution violates are put into free ones and the QP is solved again
  (the data updated in place, no new factorisation of ``H``) until no other row is
  violated; the optimum of a relaxation that is feasible is the full optimum. Where more
  than ``K`` rows would be needed, it solves with all rows. Where the
  ``daqp`` package is not installed, this falls back to ``casadi_daqp`` (same solver, same
  solutions) with a warning.
* ``casadi_daqp``: DAQP through CasADi's conic interface, rebuilt every call (~60 µs on
  the NMPC's QP); ``qpoases``: qpOASES (dense) the same way. Both are called through
  preallocated buffers (CasADi's ordinary Python call would spend ~0.5 ms converting the
  matrices).

A solver that reports failure, or returns non-finite numbers, raises :class:`QpError`;
the controller turns that into a fallback. Speed figures: ``benchmarks/nmpc_speed.py``
and docs/nmpc.md.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from types import ModuleType

import casadi as ca
import numpy as np

from tcawrist.control.nmpc_config import QpSolver
from tcawrist.control.nmpc_model import BufferedFunction

__all__ = ["DenseQp", "QpError", "QpResult", "ACCEPT_TOL", "daqp_available"]

#: largest violation of ``A x <= ub_a`` with which the bounds-only solution is accepted
ACCEPT_TOL = 1e-9

_daqp: ModuleType | None
try:  # the daqp package (optional: without it QpSolver.DAQP runs through CasADi)
    import daqp as _daqp
except ImportError:  # pragma: no cover - depends on the environment
    _daqp = None
_warned_fallback = False


def daqp_available() -> bool:
    """Whether the ``daqp`` package (the default backend) is installed."""
    return _daqp is not None


class QpError(RuntimeError):
    """The QP solver failed (infeasible, iteration limit, numerical trouble)."""


@dataclass(frozen=True)
class QpResult:
    """Solution of one QP; ``iterations`` is -1 where the solver does not report it."""

    x: np.ndarray
    iterations: int


class _CasadiBackend:
    """A solver of CasADi's conic interface (rebuilt by CasADi every call)."""

    def __init__(self, n: int, m: int, plugin: str) -> None:
        self.plugin = plugin
        opts: dict = {"error_on_fail": False}
        if plugin == "qpoases":
            opts.update({"printLevel": "none", "sparse": False, "hessian_type": "posdef"})
        self._f = ca.conic("nmpc_qp", plugin,
                           {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}, opts)
        self._call = BufferedFunction(self._f)
        names = self._f.name_in()
        self._i = {k: names.index(k) for k in ("h", "g", "a", "uba", "lba", "lbx", "ubx",
                                               "x0")}
        self._call.inputs[self._i["lba"]][...] = -np.inf

    def set_constant(self, A: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> None:
        ins, i = self._call.inputs, self._i
        for key, val in (("a", A), ("lbx", lbx), ("ubx", ubx)):
            ins[i[key]][...] = np.reshape(val, ins[i[key]].shape)

    def set_matrix(self, A: np.ndarray) -> None:
        self._call.inputs[self._i["a"]][...] = A

    def solve(self, H: np.ndarray, g: np.ndarray, ub_a: np.ndarray,
              x0: np.ndarray) -> QpResult:
        ins, i = self._call.inputs, self._i
        ins[i["h"]][...] = H
        ins[i["g"]][:, 0] = g
        ins[i["uba"]][:, 0] = ub_a
        ins[i["x0"]][:, 0] = x0
        try:
            self._call.evaluate()
        except RuntimeError as exc:  # solver plugins may raise instead of reporting
            raise QpError(f"{self.plugin}: {exc}") from None
        stats = self._call.stats()
        x = self._call.outputs[0][:, 0].copy()
        if not stats.get("success", False) or not np.all(np.isfinite(x)):
            raise QpError(f"{self.plugin}: {stats.get('return_status', 'failed')}")
        return QpResult(x=x, iterations=int(stats.get("iter_count", -1)))


class _DaqpBackend:
    """The ``daqp`` package, workspaces kept between solves (see the module docstring)."""

    def __init__(self, n: int, m: int, rows: int = 0) -> None:
        assert _daqp is not None
        self.n, self.m = n, m
        # buffers handed to DAQP once; it keeps pointers to them (no copies per solve)
        self._H = np.zeros((n, n))
        self._f = np.zeros(n)
        self._A = np.zeros((m, n))
        self._bu = np.zeros(n + m)  # [ubx; ub_a]
        self._bl = np.full(n + m, -np.inf)  # [lbx; -inf]
        self._box_u = np.zeros(n)
        self._box_l = np.zeros(n)
        self._ax = np.zeros(m)
        self._box: _daqp.Model | None = None
        self._full: _daqp.Model | None = None
        #: a row of A was active in the last full solve: skip the bounds-only try
        self._hot = False
        #: ``_A`` changed since the full workspace last saw it (:meth:`set_matrix`)
        self._A_new = False
        #: solves that needed rows of A (diagnostics)
        self.full_solves = 0
        #: passes of the last rows-mode solve (at most the number of slots, then all rows)
        self.last_passes = 0
        # the slots of rows of A (rows mode): slot i holds row _slot_row[i] (-1: none, then
        # the unit row e_0 with infinite bounds)
        self._k = rows if 0 < rows < m else 0
        k = self._k
        self._sA = np.zeros((k, n))
        self._sA[:, :1] = 1.0
        self._sbu = np.full(n + k, np.inf)
        self._sbl = np.full(n + k, -np.inf)
        self._slot_row = np.full(k, -1)
        self._sub: _daqp.Model | None = None

    def set_constant(self, A: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> None:
        self._A[...] = np.reshape(A, self._A.shape)
        self._box_l[...] = lbx
        self._box_u[...] = ubx
        self._bl[:self.n] = lbx
        self._bu[:self.n] = ubx
        self._sbl[:self.n] = lbx
        self._sbu[:self.n] = ubx
        self._sbu[self.n:] = np.inf
        self._sA[...] = 0.0
        self._sA[:, :1] = 1.0
        self._slot_row[...] = -1
        self._box = self._full = self._sub = None  # set up again with the new data
        self._hot = False

    def set_matrix(self, A: np.ndarray) -> None:
        np.copyto(self._A, A)  # the bounds-only workspace has no A: it stays as it is
        self._A_new = True

    def _run(self, model: _daqp.Model) -> tuple[np.ndarray, dict]:
        x, _, exitflag, info = model.solve()
        if exitflag < 1 or not math.isfinite(x.sum()):  # a NaN or inf anywhere: sum not finite
            self._box = self._full = self._sub = None  # a failed workspace is not reused
            raise QpError(f"daqp: exit flag {exitflag}"
                          + (" (infeasible)" if exitflag == -1 else ""))
        return x, info

    def _setup(self, A: np.ndarray, bu: np.ndarray, bl: np.ndarray) -> _daqp.Model:
        model = _daqp.Model()
        flag, _ = model.setup(self._H, self._f, A, bu, bl)
        if flag < 0:
            raise QpError(f"daqp: setup failed (exit flag {flag})")
        return model

    def solve(self, H: np.ndarray, g: np.ndarray, ub_a: np.ndarray,
              x0: np.ndarray) -> QpResult:  # noqa: ARG002 - DAQP keeps its working set
        np.copyto(self._H, H)
        np.copyto(self._f, g)  # non-finite data shows as a failure or a non-finite x
        if self._k:
            return self._solve_rows(ub_a)
        return self._solve_full(ub_a, 0, not self._hot)

    def _solve_rows(self, ub_a: np.ndarray) -> QpResult:
        """Rows mode (module docstring): the rows in the slots, others added as violated."""
        n, sA, sbu, rows = self.n, self._sA, self._sbu, self._slot_row
        # (array methods, not np.flatnonzero / np.any: their Python wrappers cost more than
        # the work on a dozen slots)
        used = (rows >= 0).nonzero()[0]
        if used.size:  # the slots' rows with this solve's data
            taken = rows[used]
            sA[used] = self._A[taken]
            sbu[n + used] = ub_a[taken]
        if self._sub is None:
            self._sub = self._setup(sA, sbu, self._sbl)
        elif self._sub.update(H=self._H, f=self._f, A=sA, bupper=sbu) < 0:
            self._sub = None
            raise QpError("daqp: update failed (H not positive definite?)")
        iterations = 0
        # rows put in a slot by this solve stay for the rest of it: each pass pins at least
        # one more slot, so there are at most as many passes as slots (without the pin, an
        # inactive row given up for a violated one can come back violated: a cycle)
        pinned = np.zeros(rows.size, dtype=bool)
        self.last_passes = 0
        while True:
            self.last_passes += 1
            if self.last_passes > self._k:  # every slot pinned: the full problem
                return self._solve_full(ub_a, iterations, False)
            x, info = self._run(self._sub)
            iterations += int(info["iterations"])
            ax = self._ax
            np.matmul(self._A, x, out=ax)
            ax -= ub_a
            ax[rows[used]] = -np.inf  # in the QP (within DAQP's tolerance)
            new = (ax > ACCEPT_TOL).nonzero()[0]
            lam = info["lam"][n:]
            if not new.size:
                break
            free = (((rows < 0) | (lam == 0.0)) & ~pinned).nonzero()[0]
            if new.size > free.size:  # more rows than free slots: all of them
                return self._solve_full(ub_a, iterations, False)
            new = new[np.argsort(-ax[new])]
            slots = free[:new.size]
            pinned[slots] = True
            rows[slots] = new
            used = (rows >= 0).nonzero()[0]
            sA[slots] = self._A[new]
            sbu[n + slots] = ub_a[new]
            if self._sub.update(A=sA, bupper=sbu) < 0:
                self._sub = None
                raise QpError("daqp: update failed")
        if lam.any():  # (-0.0 counts as zero, as lam != 0 would)
            self.full_solves += 1
        return QpResult(x=x, iterations=iterations)

    def _solve_full(self, ub_a: np.ndarray, iterations: int, box_first: bool) -> QpResult:
        """The bounds-only try (``box_first``), then the problem with every row of A."""
        if box_first:
            if self._box is None:
                self._box = self._setup(self._A[:0], self._box_u, self._box_l)
            elif self._box.update(H=self._H, f=self._f) < 0:
                self._box = None
                raise QpError("daqp: update failed (H not positive definite?)")
            x, info = self._run(self._box)
            iterations = int(info["iterations"])
            np.matmul(self._A, x, out=self._ax)
            self._ax -= ub_a
            if self.m == 0 or self._ax.max() <= ACCEPT_TOL:
                return QpResult(x=x, iterations=iterations)
        self.full_solves += 1
        self._bu[self.n:] = ub_a
        if self._full is None:
            self._full = self._setup(self._A, self._bu, self._bl)
        elif self._full.update(H=self._H, f=self._f, A=self._A if self._A_new else None,
                               bupper=self._bu) < 0:
            self._full = None
            raise QpError("daqp: update failed (H not positive definite?)")
        self._A_new = False
        x, info = self._run(self._full)
        self._hot = bool(np.any(info["lam"][self.n:] != 0.0))
        return QpResult(x=x, iterations=iterations + int(info["iterations"]))


class DenseQp:
    """A dense QP of fixed size, solver created once.

    Parameters
    ----------
    n, m
        Number of variables and of general (``A x <= ub``) constraints.
    solver
        Which solver (:class:`~tcawrist.control.nmpc_config.QpSolver`).
    rows
        ``daqp`` backend: solve with at most this many rows of ``A`` in the workspace (the
        rows active at the last solution and those violated, module docstring); 0
        (default): the bounds-only try, then all rows.

    Attributes
    ----------
    backend : str
        What actually runs: ``"daqp"`` (the package), ``"casadi:daqp"`` or
        ``"casadi:qpoases"``.
    """

    def __init__(self, n: int, m: int, solver: QpSolver = QpSolver.DAQP, *,
                 rows: int = 0) -> None:
        global _warned_fallback
        self.n, self.m, self.solver = n, m, QpSolver(solver)
        self._impl: _DaqpBackend | _CasadiBackend
        if self.solver is QpSolver.DAQP and _daqp is not None:
            self._impl, self.backend = _DaqpBackend(n, m, rows), "daqp"
        else:
            if self.solver is QpSolver.DAQP and not _warned_fallback:
                warnings.warn("the daqp package is not installed: DAQP runs through CasADi's "
                              "conic interface (same solutions, ~2x slower per QP)",
                              RuntimeWarning, stacklevel=2)
                _warned_fallback = True
            plugin = "qpoases" if self.solver is QpSolver.QPOASES else "daqp"
            self._impl, self.backend = _CasadiBackend(n, m, plugin), f"casadi:{plugin}"
        self._constant = False

    def set_constant(self, A: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> None:
        """Store the parts that do not change between solves (constraint matrix, bounds)."""
        A = np.asarray(A, float)
        if A.shape != (self.m, self.n) or np.shape(lbx) != (self.n,) \
                or np.shape(ubx) != (self.n,):
            raise ValueError(f"DenseQp.set_constant: want A ({self.m}, {self.n}), lbx and ubx "
                             f"({self.n},); got {A.shape}, {np.shape(lbx)}, {np.shape(ubx)}")
        self._impl.set_constant(A, np.asarray(lbx, float), np.asarray(ubx, float))
        self._constant = True

    def set_matrix(self, A: np.ndarray) -> None:
        """Replace the constraint matrix only (after :meth:`set_constant`), keeping the bounds
        and the solver's workspaces and working set (module docstring).

        Parameters
        ----------
        A
            Constraint matrix (m x n); copied.
        """
        if not self._constant:
            raise ValueError("DenseQp.set_matrix: call set_constant first")
        if np.shape(A) != (self.m, self.n):
            raise ValueError(f"DenseQp.set_matrix: want A ({self.m}, {self.n}), got "
                             f"{np.shape(A)}")
        self._impl.set_matrix(A)

    def solve(self, H: np.ndarray, g: np.ndarray, A: np.ndarray | None, ub_a: np.ndarray,
              lbx: np.ndarray | None, ubx: np.ndarray | None, x0: np.ndarray) -> QpResult:
        """Solve; raise :class:`QpError` on failure.

        Parameters
        ----------
        H, g
            Hessian (n x n, symmetric positive definite) and gradient (n).
        A, lbx, ubx
            Constraint matrix and bounds; all None after :meth:`set_constant` (given, they
            replace the constant ones).
        ub_a
            Upper bounds of ``A x`` (m).
        x0
            Initial guess; the ``daqp`` backend starts from its last working set instead.

        Returns
        -------
        QpResult
            Solution and the solver's iteration count.
        """
        if A is not None or lbx is not None or ubx is not None:
            if A is None or lbx is None or ubx is None:
                raise ValueError("DenseQp.solve: give all of A, lbx, ubx, or none")
            self.set_constant(A, lbx, ubx)
        elif not self._constant:
            raise ValueError("DenseQp.solve: A, lbx, ubx missing (call set_constant first)")
        return self._impl.solve(H, g, ub_a, x0)
