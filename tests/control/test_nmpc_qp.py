"""The NMPC's dense QP: the ``daqp``-package backend against CasADi's DAQP."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist.control import nmpc_qp
from tcawrist.control.nmpc_config import QpSolver
from tcawrist.control.nmpc_qp import DenseQp, QpError

pytest.importorskip("daqp")

#: the two backends solve the same QP to this (max abs difference of x)
TOL_X = 1e-7
N, M = 12, 20


def random_qp(rng: np.random.Generator, n: int = N, m: int = M, active_rows: int = 3
              ) -> tuple[np.ndarray, ...]:
    """A feasible QP: H positive definite, 0 <= x <= 2, A x <= ub with a known feasible
    point; ``active_rows`` rows of A pass through that point (likely active), the
    unconstrained minimiser lies partly outside the box."""
    L = rng.normal(size=(n, n))
    H = L @ L.T + 0.5 * np.eye(n)
    g = rng.normal(scale=5.0, size=n)
    A = rng.normal(size=(m, n))
    x_feas = rng.uniform(0.2, 1.8, size=n)
    slack = rng.uniform(0.0, 2.0, size=m)
    slack[:active_rows] = 0.0
    return H, g, A, A @ x_feas + slack, np.zeros(n), np.full(n, 2.0)


def both(A: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> tuple[DenseQp, DenseQp]:
    qa, qb = DenseQp(*A.shape[::-1], QpSolver.DAQP), DenseQp(*A.shape[::-1],
                                                              QpSolver.CASADI_DAQP)
    assert qa.backend == "daqp" and qb.backend == "casadi:daqp"
    for q in (qa, qb):
        q.set_constant(A, lbx, ubx)
    return qa, qb


def test_same_solution_as_casadi_on_random_qps() -> None:
    rng = np.random.default_rng(12)
    diffs, full = [], 0
    for i in range(40):
        H, g, A, ub, lbx, ubx = random_qp(rng)
        ub = ub + (100.0 if i % 2 else 0.0)  # every other QP: rows of A far from active
        qa, qb = both(A, lbx, ubx)
        xa = qa.solve(H, g, None, ub, None, None, np.zeros(N)).x
        xb = qb.solve(H, g, None, ub, None, None, np.zeros(N)).x
        diffs.append(np.max(np.abs(xa - xb)))
        full += qa._impl.full_solves
    assert max(diffs) < TOL_X
    assert 0 < full < 40  # both paths ran: bounds-only accepted, and the full problem


def test_sequence_with_one_workspace_matches_casadi() -> None:
    """One workspace over a drifting sequence (as in the closed loop), rows of A turning
    active and inactive again."""
    rng = np.random.default_rng(7)
    H0, g0, A, ub0, lbx, ubx = random_qp(rng)
    qa, qb = both(A, lbx, ubx)
    x_prev = np.zeros(N)
    hot = []
    for k in range(60):
        E = rng.normal(scale=0.05, size=(N, N))
        H = H0 + E @ E.T
        g = g0 + rng.normal(scale=0.3, size=N)
        ub = ub0 + (100.0 if (k // 10) % 2 else 0.0)  # rows of A inactive every other block
        ra = qa.solve(H, g, None, ub, None, None, x_prev)
        rb = qb.solve(H, g, None, ub, None, None, x_prev)
        assert np.max(np.abs(ra.x - rb.x)) < TOL_X
        hot.append(qa._impl._hot)
        x_prev = ra.x
    assert any(hot) and not all(hot)


def test_warm_start_reuses_the_workspace() -> None:
    rng = np.random.default_rng(3)
    H, g, A, ub, lbx, ubx = random_qp(rng, active_rows=0)
    ub = ub + 100.0  # rows of A far from active: the bounds-only workspace
    q = DenseQp(N, M)
    q.set_constant(A, lbx, ubx)
    cold = q.solve(H, g, None, ub, None, None, np.zeros(N))
    box = q._impl._box
    n_bounds_active = int(np.sum((cold.x < 1e-9) | (cold.x > 2.0 - 1e-9)))
    assert n_bounds_active >= 2
    assert cold.iterations >= n_bounds_active  # cold: one iteration per constraint added
    warm = q.solve(H, g, None, ub, None, None, np.zeros(N))
    assert q._impl._box is box  # same workspace, updated, not set up again
    assert warm.iterations < cold.iterations
    assert warm.iterations <= 1
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-12)
    # new constant data: set up again
    q.set_constant(A, lbx, ubx)
    q.solve(H, g, None, ub, None, None, np.zeros(N))
    assert q._impl._box is not box


def test_bounds_and_constraints_respected() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        H, g, A, ub, lbx, ubx = random_qp(rng)
        q = DenseQp(N, M)
        q.set_constant(A, lbx, ubx)
        x = q.solve(H, g, None, ub, None, None, np.zeros(N)).x
        assert np.all(x >= lbx - 1e-9) and np.all(x <= ubx + 1e-9)
        assert np.all(A @ x <= ub + 1e-6)  # DAQP's primal tolerance
    # an unconstrained minimiser far outside the box lands on the bounds
    q = DenseQp(N, M)
    q.set_constant(np.zeros((M, N)), lbx, ubx)
    x = q.solve(np.eye(N), np.r_[np.full(6, 50.0), np.full(6, -50.0)], None, np.ones(M),
                None, None, np.zeros(N)).x
    np.testing.assert_allclose(x, np.r_[np.zeros(6), np.full(6, 2.0)], atol=1e-12)


def test_failure_is_qp_error_and_recovers() -> None:
    rng = np.random.default_rng(9)
    H, g, A, ub, lbx, ubx = random_qp(rng)
    q = DenseQp(N, M)
    q.set_constant(np.abs(A), lbx, ubx)
    with pytest.raises(QpError, match="infeasible"):  # |A| x <= -1 with x >= 0
        q.solve(H, g, None, np.full(M, -1.0), None, None, np.zeros(N))
    with pytest.raises(QpError):
        q.solve(H, np.full(N, np.nan), None, np.full(M, 1e3), None, None, np.zeros(N))
    with pytest.raises(QpError):
        q.solve(-np.eye(N), g, None, np.full(M, 1e3), None, None, np.zeros(N))
    ref = DenseQp(N, M, QpSolver.CASADI_DAQP)
    ref.set_constant(np.abs(A), lbx, ubx)
    ub_ok = np.abs(A) @ np.full(N, 1.0)
    x = q.solve(H, g, None, ub_ok, None, None, np.zeros(N)).x
    np.testing.assert_allclose(x, ref.solve(H, g, None, ub_ok, None, None, np.zeros(N)).x,
                               atol=TOL_X)


def test_interface_checks() -> None:
    q = DenseQp(N, M)
    with pytest.raises(ValueError, match="set_constant"):
        q.solve(np.eye(N), np.zeros(N), None, np.ones(M), None, None, np.zeros(N))
    with pytest.raises(ValueError, match="all of A"):
        q.solve(np.eye(N), np.zeros(N), np.zeros((M, N)), np.ones(M), None, None,
                np.zeros(N))
    with pytest.raises(ValueError, match="want A"):
        q.set_constant(np.zeros((M, N + 1)), np.zeros(N), np.ones(N))
    # A and bounds given with the solve replace the constant ones
    x = q.solve(np.eye(N), np.full(N, -5.0), np.zeros((M, N)), np.ones(M), np.zeros(N),
                np.ones(N), np.zeros(N)).x
    np.testing.assert_allclose(x, np.ones(N), atol=1e-12)


def test_without_the_package_daqp_runs_through_casadi(monkeypatch: pytest.MonkeyPatch
                                                       ) -> None:
    monkeypatch.setattr(nmpc_qp, "_daqp", None)
    monkeypatch.setattr(nmpc_qp, "_warned_fallback", False)
    with pytest.warns(RuntimeWarning, match="daqp package is not installed"):
        q = DenseQp(N, M, QpSolver.DAQP)
    assert q.backend == "casadi:daqp"
    assert not nmpc_qp.daqp_available()
