"""An interval that sees model error: the segment bootstrap beside the Gauss-Newton intervals.

The Gauss-Newton covariance ``s^2 (J^T J)^-1`` assumes that the residuals are white noise.
When the model's *structure* differs from the plant (a link mass, joint friction, a
convection law the model does not have), the residuals are a slow, strongly correlated
signal, and that covariance is far too narrow: the estimate is biased by the model error,
and how much depends on which parts of the experiment the fit weighs most.

The **segment bootstrap** measures that dependence. The fitted part of the log is cut into
contiguous segments of about one thermal time constant (the correlation time of the model
error); a bootstrap replicate draws as many segments with replacement (multinomial
weights ``w_b``) and refits the weighted problem by one Gauss-Newton step from the
estimate, which is exact to first order::

    dz* = -(sum_b w_b J_b^T J_b)^-1 sum_b w_b J_b^T r_b

with ``J_b`` and ``r_b`` the exact weighted sensitivity and residual rows of segment ``b``
(the same ``J`` as the Gauss-Newton covariance, so the replicates cost one small solve
each). With white residuals the replicate spread equals the Gauss-Newton standard
deviation; with model error, segments pull the estimate in different directions and the
spread grows with it. The interval is the percentile interval of ``theta + dz*``.

What it cannot see: a bias that every segment shares (then no re-weighting of the data
moves the estimate). A missing link mass, for example, changes the gravity stiffness, and
the fitted ``c`` absorbs it exactly: the fit is perfect, the residuals are white noise and
no data-only interval can show the 2 % shift of ``c``. For that the **model-error
interval** adds the *consider* shifts of the constants the fit holds but the plant may not
share (a "consider covariance"): for each held structural constant ``q_i`` with a stated
error range ``[lo_i, hi_i]``, the estimate a model with ``q_i + d`` would have fitted is, to
first order, ``theta + s_i d`` with ::

    s_i = -(J^T J)^-1 J^T J_{q_i}

(``J_{q_i}`` the sensitivity of the residuals to ``q_i``, from the same recursion). The
interval is ``theta -/+ t_{0.975} max(std_GN, std_boot)`` widened by the sum over the held
constants of the range of ``s_i d`` (worst case, so it is conservative).
:data:`CONSIDER` lists the default ranges; they are assumptions about how far a real rig
may differ from the start model's structure, stated in docs/identification.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["BootstrapResult", "segment_bootstrap", "segment_length", "CONSIDER",
           "consider_columns", "consider_sensitivity", "parse_consider", "KNOWN_CONSIDER"]

#: Held structural constants of the model-error interval and the range of their error:
#: ``link_mass`` and ``M`` relative (the links' mass and inertia together; -1 = none at
#: all), ``friction`` (N m) and ``kappa`` (1/K) absolute, added to the start value (never
#: below zero). The defaults span a rig without link mass to one with twice it, a plate
#: 20 % off and the twin's joint friction (2 mN m). ``kappa`` (convection growing with
#: temperature, the twin's 0.002/K) is not a default: without it the fitted ``lambda``
#: (or ``c`` and ``C_th`` in its place) is the value at the log's operating temperatures,
#: and asking for it (``kappa=0:0.002``) widens the interval by about a third.
CONSIDER: dict[str, tuple[float, float]] = {
    "link_mass": (-1.0, 1.0),
    "M": (-0.2, 0.2),
    "friction": (0.0, 2e-3),
}

#: Ranges accepted by name in ``--consider`` beside those of :data:`CONSIDER`.
KNOWN_CONSIDER: tuple[str, ...] = ("link_mass", "M", "friction", "kappa")


def parse_consider(text: str) -> dict[str, tuple[float, float]]:
    """``"link_mass=-1:1,friction=0:0.002"`` -> ranges; ``"none"`` -> ``{}``.

    Raises
    ------
    ValueError
        A malformed item or an unknown constant.
    """
    text = text.strip()
    if text.lower() in ("", "none"):
        return {}
    out: dict[str, tuple[float, float]] = {}
    for item in text.split(","):
        name, _, rng = item.strip().partition("=")
        name = name.strip()
        if name not in KNOWN_CONSIDER:
            raise ValueError(f"--consider: unknown constant {name!r} (known: "
                             f"{', '.join(KNOWN_CONSIDER)})")
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ValueError(f"--consider: expected name=low:high like friction=0:0.002, got "
                             f"{item.strip()!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"--consider: {name}: need finite low <= high, got {rng!r}")
        out[name] = (lo, hi)
    return out

#: Fewest samples in a bootstrap segment.
MIN_SEGMENT_SAMPLES = 20
#: Fewest segments for a bootstrap (fewer: no interval).
MIN_SEGMENTS = 4


@dataclass(frozen=True)
class BootstrapResult:
    """Segment-bootstrap replicates of the decision variables.

    Attributes
    ----------
    theta : ndarray (B, n_theta)
        Replicates of the fitted decision variables (log factors or linear).
    std : ndarray (n_theta,)
        Their standard deviation.
    low, high : ndarray (n_theta,)
        Percentile interval of the decision variables at the requested confidence.
    segments : int
        Number of segments the fitted part was cut into.
    segment_s : float
        Length of one segment (s).
    replicates : int
        Number of bootstrap replicates.
    seed : int
        Seed of the resampling.
    """

    theta: np.ndarray
    std: np.ndarray
    low: np.ndarray
    high: np.ndarray
    segments: int
    segment_s: float
    replicates: int
    seed: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no replicates)."""
        return {"method": "segment bootstrap (linearised refit)", "segments": self.segments,
                "segment_s": self.segment_s, "replicates": self.replicates, "seed": self.seed,
                "theta_std": self.std.tolist()}


def segment_length(n_train: int, dt: float, time_constant_s: float) -> int:
    """Samples per segment: one thermal time constant, at least 20 samples, >= 4 segments."""
    want = max(MIN_SEGMENT_SAMPLES, int(round(time_constant_s / dt)))
    return max(MIN_SEGMENT_SAMPLES, min(want, n_train // MIN_SEGMENTS))


def segment_bootstrap(J: np.ndarray, r: np.ndarray, row_sample: np.ndarray, theta: np.ndarray,
                      seg_len: int, dt: float, n_boot: int = 2000, seed: int = 0,
                      confidence: float = 0.95) -> BootstrapResult | None:
    """Segment bootstrap of a weighted least-squares fit, linearised at its solution.

    Parameters
    ----------
    J : ndarray (n_res, n_z)
        Weighted sensitivity of the residuals to ``z = (theta, free x0)``.
    r : ndarray (n_res,)
        Weighted residuals at the solution.
    row_sample : ndarray (n_res,)
        Sample index of every residual row.
    theta : ndarray (n_theta,)
        Fitted decision variables (the first ``n_theta`` entries of ``z``).
    seg_len : int
        Samples per segment (:func:`segment_length`).
    dt : float
        Sample period (s).
    n_boot : int
        Replicates.
    seed : int
        Seed of the resampling (the result is deterministic).
    confidence : float
        Level of the percentile interval.

    Returns
    -------
    BootstrapResult or None
        None when the fitted part has fewer than :data:`MIN_SEGMENTS` segments.
    """
    n_th = theta.size
    seg = np.asarray(row_sample) // int(seg_len)
    n_seg = int(seg.max()) + 1 if seg.size else 0
    # the last, shorter segment joins the one before it
    counts = np.bincount(seg, minlength=n_seg)
    if n_seg >= 2 and counts[-1] < 0.5 * counts.max():
        seg = np.minimum(seg, n_seg - 2)
        n_seg -= 1
    if n_seg < MIN_SEGMENTS:
        return None
    nz = J.shape[1]
    H = np.zeros((n_seg, nz, nz))
    g = np.zeros((n_seg, nz))
    for b in range(n_seg):
        rows = seg == b
        Jb = J[rows]
        H[b] = Jb.T @ Jb
        g[b] = Jb.T @ r[rows]
    rng = np.random.default_rng(seed)
    w = rng.multinomial(n_seg, np.full(n_seg, 1.0 / n_seg), size=n_boot).astype(float)
    Hw = np.einsum("kb,bij->kij", w, H)
    gw = w @ g
    # a tiny ridge keeps replicates that drop the first segment (where x0 lives) solvable
    ridge = 1e-12 * np.max(np.abs(np.diagonal(H.sum(axis=0))))
    Hw[:, np.arange(nz), np.arange(nz)] += ridge
    dz = -np.linalg.solve(Hw, gw[:, :, None])[:, :, 0]
    th = theta[None, :] + dz[:, :n_th]
    alpha = 0.5 * (1.0 - confidence)
    lo, hi = np.quantile(th, [alpha, 1.0 - alpha], axis=0)
    return BootstrapResult(theta=th, std=th.std(axis=0, ddof=1), low=lo, high=hi,
                           segments=n_seg, segment_s=float(seg_len * dt), replicates=n_boot,
                           seed=seed)


def consider_columns(p: np.ndarray, fitted: Sequence[str],
                     consider: Mapping[str, tuple[float, float]], start: Any = None
                     ) -> tuple[list[str], np.ndarray, list[tuple[float, float]]]:
    """``dp/dq`` of the held structural constants ``q`` and their error ranges.

    Parameters
    ----------
    p
        Model constants at the estimate.
    fitted
        Fitted parameter names (a fitted constant is not a consider constant).
    consider
        Name -> (low, high) error range (see :data:`CONSIDER`).
    start
        Unused; kept for a future per-parameter-set default.

    Returns
    -------
    names, D (n_p, n_c), ranges
    """
    from tcawrist.ident import parameters as par

    del start
    groups = {n[:-1] if n[-1:] in "123" and n[:-1] in par.PARAMETERS else n for n in fitted}
    names, cols, ranges = [], [], []
    for name, (lo, hi) in consider.items():
        if name in groups or (name == "link_mass" and "m" in groups):
            continue
        col = np.zeros(p.size)
        if name == "link_mass":
            i = par.constant_index("m")
            col[i] = p[i]
            j = par.constant_index("I_link")
            col[j:j + 3] = p[j:j + 3]
            lo = max(lo, -1.0)
        elif name == "M":
            i = par.constant_index("M")
            col[i] = p[i]
            lo = max(lo, -1.0)
        elif name in ("friction", "kappa"):
            i = par.constant_index(name)
            col[i] = 1.0
            lo = max(lo, -float(p[i]))
        else:
            raise ValueError(f"consider: unknown constant {name!r} (known: "
                             f"{', '.join(CONSIDER)})")
        if hi < lo:
            raise ValueError(f"consider: range of {name!r} is empty ({lo} > {hi})")
        names.append(name)
        cols.append(col)
        ranges.append((float(lo), float(hi)))
    D = np.column_stack(cols) if cols else np.zeros((p.size, 0))
    return names, D, ranges


def consider_sensitivity(J: np.ndarray, J_cons: np.ndarray, n_theta: int) -> np.ndarray:
    """``d theta_hat / d q`` (n_theta, n_c): the refit's shift per unit error of ``q``."""
    if J_cons.shape[1] == 0:
        return np.zeros((n_theta, 0))
    S = -np.linalg.lstsq(J, J_cons, rcond=None)[0]
    return S[:n_theta]
