"""Which parameters a log determines: local identifiability from the exact output sensitivity.

At the fitted trajectory, the weighted sensitivity ``J = d r / d log(p_j)`` of the simulated
outputs with respect to each candidate parameter (a common factor on all three TCAs) is
computed exactly (:func:`.solver.sensitivities`). The initial state is a nuisance: its
directions are projected out. Because ``J`` is weighted by the estimated noise, ``J^T J`` is
the Fisher information of the log parameters, and for a singular value ``s_i`` of ``J`` with
right singular vector ``v_i``, the combination ``sum_j v_ij log p_j`` is determined to a
standard deviation of ``1 / s_i`` (relative). A combination with a standard deviation above
:data:`PRACTICAL_LIMIT` is *practically unidentifiable* from this log; an (almost) zero
singular value means *structurally* unidentifiable. A greedy subset selection (most
sensitive first, keep a parameter only while every kept one stays below the limit) names
a set that the log can determine.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tcawrist.ident import parameters as par
from tcawrist.ident.collocation import blocks

if TYPE_CHECKING:
    from tcawrist.ident.solver import Problem, Solution

__all__ = ["Identifiability", "analyse", "PRACTICAL_LIMIT"]

#: Relative standard deviation above which a parameter combination counts as unidentifiable.
PRACTICAL_LIMIT = 0.1


@dataclass(frozen=True)
class Identifiability:
    """Result of :func:`analyse`.

    Attributes
    ----------
    candidates
        Parameters examined (log of a common factor each).
    singular_values
        Of the weighted, x0-projected sensitivity, largest first.
    rank
        Number of combinations determined to better than :data:`PRACTICAL_LIMIT`.
    directions
        Per singular value: ``{"std": 1/s, "combination": {name: coefficient}}``.
    marginal_std
        Relative std of each candidate fitted *alone* (others held): ``1 / ||J_j||``.
    correlation
        Correlation matrix of the candidates if all were fitted (None if singular).
    identifiable_subset
        Greedy selection of candidates the log determines together.
    """

    candidates: tuple[str, ...]
    singular_values: tuple[float, ...]
    rank: int
    directions: list[dict[str, Any]]
    marginal_std: dict[str, float]
    correlation: np.ndarray | None
    identifiable_subset: tuple[str, ...]

    @property
    def unidentifiable(self) -> list[dict[str, Any]]:
        """The directions with a std above :data:`PRACTICAL_LIMIT`."""
        return self.directions[self.rank:]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"candidates": list(self.candidates),
                "singular_values": list(self.singular_values), "rank": self.rank,
                "practical_limit": PRACTICAL_LIMIT, "directions": self.directions,
                "marginal_std": self.marginal_std,
                "correlation": None if self.correlation is None else self.correlation.tolist(),
                "identifiable_subset": list(self.identifiable_subset)}

    def summary(self) -> list[str]:
        """Human-readable lines."""
        lines = [f"identifiability of {', '.join(self.candidates)} (log factors): "
                 f"{self.rank} of {len(self.candidates)} combinations determined to < "
                 f"{PRACTICAL_LIMIT:.0%}"]
        for d in self.unidentifiable:
            combo = " ".join(f"{c:+.2f} log {n}" for n, c in d["combination"].items()
                             if abs(c) >= 0.05)
            lines.append(f"  undetermined: {combo}  (std {d['std']:.3g})")
        lines.append(f"  identifiable subset: {', '.join(self.identifiable_subset) or 'none'}")
        return lines


def _worst_std(J: np.ndarray) -> float:
    H = J.T @ J
    try:
        c = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.inf
    d = np.diag(c)
    return float(np.sqrt(d.max())) if np.all(d > 0) else np.inf


def analyse(prob: Problem, sol: Solution, p_hat: np.ndarray,
            candidates: Sequence[str]) -> Identifiability:
    """Local identifiability of ``candidates`` at the solution (see the module docstring)."""
    from tcawrist.ident.solver import sensitivities

    names = tuple(candidates)
    D = par.dp_dtheta(p_hat, names, np.zeros(len(names)))
    b = blocks(prob.ode, sol.nodes, sol.stages, prob.U, p_hat, prob.h)
    _, S_n, _, _ = sensitivities(b, D, prob.x0_free, with_affine=False)
    w = (1.0 / prob.sigma)[None, :, None]
    J = (S_n[prob.meas_nodes][:, prob.channels, :] * w)[prob.mask()]
    nth = len(names)
    Jp, Jx = J[:, :nth], J[:, nth:]
    if Jx.shape[1]:
        Q, _ = np.linalg.qr(Jx)
        Jp = Jp - Q @ (Q.T @ Jp)
    _, s, Vt = np.linalg.svd(Jp, full_matrices=False)
    std = np.where(s > 0, 1.0 / np.maximum(s, 1e-300), np.inf)
    rank = int(np.sum(std < PRACTICAL_LIMIT))
    directions = []
    for i in range(len(s)):
        v = Vt[i] * np.sign(Vt[i][np.argmax(np.abs(Vt[i]))])
        directions.append({"std": float(std[i]),
                           "combination": {n: float(c) for n, c in zip(names, v, strict=True)}})
    norms = np.linalg.norm(Jp, axis=0)
    marginal = {n: float(1.0 / v) if v > 0 else float("inf")
                for n, v in zip(names, norms, strict=True)}
    corr = None
    if s[-1] > 1e-9 * s[0]:
        cov = np.linalg.inv(Jp.T @ Jp)
        d = np.sqrt(np.diag(cov))
        corr = cov / np.outer(d, d)
    chosen: list[int] = []
    for j in range(nth):
        trial = [*chosen, int(j)]
        if _worst_std(Jp[:, trial]) < PRACTICAL_LIMIT:
            chosen = trial
    subset = tuple(names[j] for j in sorted(chosen))
    return Identifiability(candidates=names, singular_values=tuple(float(v) for v in s),
                           rank=rank, directions=directions, marginal_std=marginal,
                           correlation=corr, identifiable_subset=subset)
