"""System identification of a TCA wrist from an open-loop log: :func:`identify`.

Simulation-error minimisation with exact derivatives: the model (the compiled Lagrangian of
:mod:`tcawrist.model`) is discretised on the log's sample grid by lifted Radau IIA steps
(:mod:`.collocation`) and the weighted least-squares error of the simulated tilt
``(tx, ty) = sin(theta/2)(cos phi, sin phi)`` (and of the temperatures, when the log has them)
is minimised over the chosen parameters and the initial state by constrained Gauss-Newton
(:mod:`.solver`). Confidence intervals come from the Gauss-Newton covariance
``s^2 (J^T J)^-1`` at the optimum, with ``s^2`` estimated from the residuals; an
identifiability analysis (:mod:`.identifiability`) tells which parameters the log determines.
The last part of the log is held out and predicted by free-run simulation with the start
and the fitted parameters (:mod:`.validation`).

Identifiability in short (docs/identification.md): from the pose alone, the static bend is
``c dT / k`` and the temperature obeys ``C_th dT/dt = P - lambda dT``, so the pose depends on
the thermal time constant ``C_th / lambda`` and on the gain ``c / (k lambda)`` only (up to the
small gravity and inertia terms): ``k``, ``c``, ``lambda`` and ``C_th`` are not separately
identifiable. The default fit is therefore ``c, C_th`` from the pose alone and
``c, C_th, lam`` when temperatures are logged; everything else is held at the start value.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from tcawrist.ident import parameters as par
from tcawrist.ident.collocation import OdeEvaluator, blocks
from tcawrist.ident.data import (
    MIN_SAMPLES,
    IdentData,
    IdentificationError,
    Preprocessing,
    check_excitation,
    check_pose_units,
    prepare,
)
from tcawrist.ident.identifiability import Identifiability, analyse
from tcawrist.ident.solver import Problem, Solution, sensitivities, solve
from tcawrist.ident.uncertainty import (
    CONSIDER,
    BootstrapResult,
    consider_columns,
    consider_sensitivity,
    segment_bootstrap,
    segment_length,
)
from tcawrist.ident.validation import Validation, validate
from tcawrist.model.wrist import WristModel
from tcawrist.params import WristParams
from tcawrist.sim.integrators import IntervalIntegrator
from tcawrist.sim.result import SimResult

__all__ = ["FitOptions", "Estimate", "IdentResult", "identify", "default_fit",
           "DEFAULT_POSE_ONLY", "DEFAULT_WITH_TEMPERATURES", "CANDIDATES"]

#: Longest RK4 substep of the reference simulations (s): stable on the ~7 Hz mode.
RK4_MAX_STEP_S = 0.005
#: Fitted by default when the log has no temperatures (identifiable from the pose).
DEFAULT_POSE_ONLY: tuple[str, ...] = ("c", "C_th")
#: Fitted by default when all three temperatures are logged.
DEFAULT_WITH_TEMPERATURES: tuple[str, ...] = ("c", "C_th", "lam")
#: Parameters examined by the identifiability analysis, in order of preference for the
#: identifiable subset it proposes.
CANDIDATES: tuple[str, ...] = ("c", "C_th", "lam", "k", "b", "M")


@dataclass(frozen=True)
class FitOptions:
    """Settings of :func:`identify`.

    Attributes
    ----------
    holdout
        Fraction of the log, at its end, held out for validation.
    steps_per_sample
        Radau steps per sample period.
    pose_noise_deg, temp_noise_C
        Initial guess of the measurement noise (weights); the fit re-estimates both from
        its residuals before the confidence intervals are computed.
    max_iter, tol
        Gauss-Newton iteration limit and tolerance (see :func:`.solver.solve`).
    confidence
        Level of the confidence intervals.
    bootstrap, bootstrap_seed, segment_s
        Replicates, seed and segment length (s; default one thermal time constant) of the
        segment bootstrap (:mod:`.uncertainty`); 0 replicates: none.
    consider
        Held structural constants and the range of their error for the model-error interval
        (:data:`.uncertainty.CONSIDER`, the default); ``{}``: none.
    max_samples
        Memory bound: longer logs are decimated (never coarser than ``tau / 20``), then
        truncated, to this many samples (about 50 kB per fitted sample during the fit, so
        20 000 samples stay below about 0.8 GB).
    max_gap_periods
        Longest gap in a log (sample periods) that resampling bridges.
    command_timeout_s
        In a rig log (``meta["rig_log"]``), the device holds a power at most this long
        after the last command (its command watchdog), then zero: used in gaps.
    """

    holdout: float = 0.3
    steps_per_sample: int = 1
    pose_noise_deg: float = 0.05
    temp_noise_C: float = 0.5
    max_iter: int = 50
    tol: float = 1e-9
    confidence: float = 0.95
    bootstrap: int = 2000
    bootstrap_seed: int = 0
    segment_s: float | None = None
    consider: Mapping[str, tuple[float, float]] | None = None
    max_samples: int = 20_000
    max_gap_periods: float = 4.0
    command_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if self.max_samples < 2 * MIN_SAMPLES:
            raise ValueError(f"max_samples must be >= {2 * MIN_SAMPLES}, got {self.max_samples}")
        if not self.max_gap_periods >= 1:
            raise ValueError(f"max_gap_periods must be >= 1, got {self.max_gap_periods}")
        if self.bootstrap < 0:
            raise ValueError(f"bootstrap must be >= 0 replicates, got {self.bootstrap}")
        if self.steps_per_sample < 1:
            raise ValueError(f"steps_per_sample must be >= 1, got {self.steps_per_sample}")
        if not (self.pose_noise_deg > 0 and self.temp_noise_C > 0):
            raise ValueError("pose_noise_deg and temp_noise_C must be > 0")
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")


@dataclass(frozen=True)
class Estimate:
    """One fitted parameter (per-TCA arrays for the common-factor groups).

    Attributes
    ----------
    name, unit, description
        See :data:`tcawrist.ident.parameters.PARAMETERS`.
    start, value, std, ci_low, ci_high : tuple of float
        SI values of the constants the parameter sets (1 or 3 entries); the CI is the
        Gauss-Newton one (white-noise residuals, the model's structure taken as right).
    theta, theta_std : float
        The decision variable (log factor on the start value, or linear) and its std.
    me_low, me_high : tuple of float
        The model-error interval (:mod:`.uncertainty`): segment bootstrap plus the shifts
        the held structural constants could cause.
    boot_std : float
        Segment-bootstrap std of ``theta``.
    consider : dict
        Per held constant, the range of the shift of ``theta`` its error range could cause.
    """

    name: str
    unit: str
    description: str
    start: tuple[float, ...]
    value: tuple[float, ...]
    std: tuple[float, ...]
    ci_low: tuple[float, ...]
    ci_high: tuple[float, ...]
    theta: float
    theta_std: float
    me_low: tuple[float, ...] = ()
    me_high: tuple[float, ...] = ()
    boot_std: float = math.nan
    consider: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def relative_std(self) -> float:
        """Standard deviation relative to the value (the std of log value, to first order)."""
        if par.spec(self.name).transform is par.Transform.LOG:
            return self.theta_std
        v = abs(self.value[0])
        return self.std[0] / v if v > 0 else math.inf

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"name": self.name, "unit": self.unit, "description": self.description,
                "start": list(self.start), "value": list(self.value), "std": list(self.std),
                "ci_low": list(self.ci_low), "ci_high": list(self.ci_high),
                "theta": self.theta, "theta_std": self.theta_std,
                "model_error_low": list(self.me_low), "model_error_high": list(self.me_high),
                "bootstrap_theta_std": self.boot_std,
                "consider_theta_shift": {k: list(v) for k, v in self.consider.items()}}


@dataclass
class IdentResult:
    """Everything :func:`identify` found.

    Attributes
    ----------
    names
        Fitted parameters.
    held
        Parameters of :data:`CANDIDATES` held at their start values.
    estimates
        One :class:`Estimate` per fitted parameter.
    correlation
        Correlation matrix of the fitted parameters.
    params, start
        Fitted and start parameter sets.
    identifiability
        Analysis of :data:`CANDIDATES` at the solution.
    validation
        Held-out prediction, start vs fitted parameters.
    noise
        Estimated measurement noise: ``pose_deg`` (per tilt component, as an angle) and
        ``temperature_C`` (if measured).
    temperatures_used
        Per TCA: were its temperatures fitted?
    dof
        Residual degrees of freedom.
    solution
        Raw solver output.
    runtime_s
        Wall time of the identification.
    bootstrap
        Segment bootstrap (:mod:`.uncertainty`), None when the log is too short for it.
    preprocessing
        Resampling and decimation done before the fit.
    pose_source
        ``"measured"`` or ``"true"``: which pose columns were fitted.
    temperatures, temperatures_note
        ``"measured"`` (fitted) or ``"unmeasured"`` (pose-only fit) and why.
    warnings
        Problems found (poorly identified parameters, no convergence).
    """

    names: tuple[str, ...]
    held: tuple[str, ...]
    estimates: list[Estimate]
    correlation: np.ndarray
    params: WristParams
    start: WristParams
    identifiability: Identifiability
    validation: Validation
    noise: dict[str, float]
    temperatures_used: tuple[bool, bool, bool]
    dof: int
    solution: Solution
    runtime_s: float
    data: IdentData
    bootstrap: BootstrapResult | None = None
    preprocessing: Preprocessing | None = None
    pose_source: str = "true"
    temperatures: str = "measured"
    temperatures_note: str = ""
    warnings: list[str] = field(default_factory=list)

    def estimate(self, name: str) -> Estimate:
        """The estimate of one parameter."""
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(f"{name!r} was not fitted (fitted: {', '.join(self.names)})")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report: estimates, CIs, correlations, identifiability, validation.

        Non-finite numbers (an undetermined direction's infinite std) become None.
        """
        return _finite({
            "source": self.data.source,
            "fitted": list(self.names),
            "held_at_start": list(self.held),
            "start_params": self.start.name,
            "estimates": [e.to_dict() for e in self.estimates],
            "correlation": self.correlation.tolist(),
            "noise": self.noise,
            "temperatures_used": list(self.temperatures_used),
            "pose_source": self.pose_source,
            "temperatures": self.temperatures,
            "temperatures_note": self.temperatures_note,
            "preprocessing": None if self.preprocessing is None else
            self.preprocessing.to_dict(),
            "bootstrap": None if self.bootstrap is None else self.bootstrap.to_dict(),
            "samples": {"total": self.data.n, "fitted": self.data.n_train,
                        "dt_s": self.data.dt},
            "dof": self.dof,
            "solver": {"iterations": self.solution.iterations,
                       "converged": self.solution.converged,
                       "objective": self.solution.objective,
                       "max_defect": self.solution.max_defect},
            "identifiability": self.identifiability.to_dict(),
            "validation": self.validation.to_dict(),
            "runtime_s": self.runtime_s,
            "warnings": list(self.warnings),
        })


def _finite(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _exp(x: float) -> float:
    """``exp`` that saturates at ``exp(700)`` instead of overflowing (undetermined stds)."""
    return math.exp(min(float(x), 700.0)) if math.isfinite(x) or x < 0 else math.exp(700.0)


def default_fit(data: IdentData) -> tuple[str, ...]:
    """The default fitted set for a log: see the module docstring."""
    return DEFAULT_WITH_TEMPERATURES if data.temps_measured.all() else DEFAULT_POSE_ONLY


def _group(name: str) -> str:
    return name[:-1] if name[-1] in "123" and name[:-1] in par.PARAMETERS else name


def select(data: IdentData, fit: Sequence[str] | str | None, fix: Sequence[str] | str
           ) -> tuple[str, ...]:
    """Fitted names: ``fit`` (default: :func:`default_fit`) without those in ``fix``.

    A fixed common name (``c``) also removes its per-TCA names (``c1`` ...).
    """
    names = default_fit(data) if fit is None else par.parse_names(fit)
    fixed = par.parse_names(fix) if fix else ()
    out = tuple(n for n in names if n not in fixed and _group(n) not in fixed)
    if not out:
        raise IdentificationError("nothing to fit: every parameter is fixed (check --fit/--fix)")
    return out


def _problem(data: IdentData, model: WristModel, start_p: np.ndarray, names: tuple[str, ...],
             opts: FitOptions, sigma: np.ndarray) -> tuple[Problem, np.ndarray]:
    m = opts.steps_per_sample
    n = data.n_train
    U = np.repeat(data.u[: n - 1], m, axis=0)
    y = np.column_stack([data.tilt[:n], data.temps[:n]])
    x0 = np.zeros(7)
    x0[:2] = data.tilt[0]
    T_amb = model.params.environment.ambient_C
    first = data.temps[0]
    x0[4:] = np.where(np.isfinite(first), first, T_amb)
    free = np.array([True] * 4 + list(data.temps_measured))
    prob = Problem(
        ode=OdeEvaluator(model), U=U, h=data.dt / m, meas_nodes=np.arange(n) * m, y=y,
        sigma=sigma,
        p_of_theta=lambda th: par.p_of_theta(start_p, names, th),
        dp_dtheta=lambda th: par.dp_dtheta(start_p, names, th),
        x0_free=free)
    return prob, x0


def _initial_trajectory(model: WristModel, prob: Problem, x0: np.ndarray, m: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    # RK4 must resolve the ~7 Hz mechanical mode: at most 5 ms per substep
    integ = IntervalIntegrator(model, prob.h, "rk4",
                               substeps=max(1, math.ceil(prob.h / RK4_MAX_STEP_S - 1e-9)))
    nodes = np.vstack([x0, integ.run(x0, prob.U)])
    stages = nodes[:-1] + (nodes[1:] - nodes[:-1]) / 3.0
    return nodes, stages


def _noise(prob: Problem, nodes: np.ndarray, nz: int) -> np.ndarray:
    """Per-channel noise std from the residuals (pose pooled, temperatures pooled)."""
    e = prob.raw_errors(nodes)
    sig = prob.sigma.copy()
    n_total = int(np.isfinite(e).sum())
    frac = max(1.0, n_total / max(1, n_total - nz))
    for cols in ([0, 1], [2, 3, 4]):
        v = e[:, cols]
        v = v[np.isfinite(v)]
        if v.size:
            sig[cols] = max(math.sqrt(float(v @ v) / v.size * frac), 1e-12)
    return sig


#: Pairs of parameters that the pose (and temperatures) determine only in combination.
STRUCTURAL_PAIRS: dict[frozenset[str], str] = {
    frozenset({"k", "c"}): "c and k enter only as c/k (the static bend is c dT/k); only "
                           "gravity separates them, weakly",
    frozenset({"c", "lam"}): "from the pose alone c and lambda enter as c/lambda (the "
                             "temperature rise is P/lambda and is not measured)",
    frozenset({"C_th", "lam"}): "from the pose alone C_th and lambda enter as C_th/lambda "
                                "(the thermal time constant)",
}


def structural_warnings(names: Sequence[str], temperatures: bool) -> list[str]:
    """Warnings, before any fit, for fitted pairs the theory says are not separable."""
    out = []
    groups = [_group(n) for n in names]
    for pair, why in STRUCTURAL_PAIRS.items():
        if temperatures and "lam" in pair:
            continue
        if pair <= set(groups):
            a, b = sorted(pair)
            out.append(f"'{a}' and '{b}' are fitted together but {why}: expect a correlation "
                       f"near ±1 and wide intervals; fix one (e.g. --fix {a})")
    return out


def identify(log: SimResult, start: WristParams, fit: Sequence[str] | str | None = None,
             fix: Sequence[str] | str = (), options: FitOptions | None = None,
             on_progress: Callable[[float, float], None] | None = None) -> IdentResult:
    """Fit wrist parameters to an open-loop log by simulation-error minimisation.

    Parameters
    ----------
    log
        The log (:func:`tcawrist.ident.logs.read_ident_log` or
        :func:`tcawrist.sim.read_log`); temperatures may be NaN (not measured). Its
        ``meta["pose_source"]`` and ``meta["temperatures"]`` are reported.
    start
        Start parameters; everything not fitted is held at these values.
    fit
        Parameters to fit (names of :data:`tcawrist.ident.parameters.PARAMETERS`, e.g.
        ``"c,C_th"`` or ``["k", "c1", "c2", "c3"]``); default :func:`default_fit`.
    fix
        Parameters removed from the fitted set.
    options
        :class:`FitOptions`.
    on_progress
        Called with ``(Gauss-Newton iterations done, iteration limit)`` after each
        iteration and once at the end with ``(limit, limit)``.

    Returns
    -------
    IdentResult

    Raises
    ------
    IdentificationError
        A log that cannot identify the chosen parameters (too short, a gap too long to
        resample, an impossible power, radians in the pose columns, a fitted TCA never
        excited), with the problem named.
    """
    t_start = time.perf_counter()
    opts = options or FitOptions()
    tau = start.thermal_time_constant_s
    data, pre = prepare(log, opts.holdout, max_power_W=start.max_power_W,
                        max_samples=opts.max_samples, max_gap_periods=opts.max_gap_periods,
                        time_constant_s=tau,
                        hold_s=opts.command_timeout_s if log.meta.get("rig_log") else None)
    meta_T = str(log.meta.get("temperatures", "")) or (
        "measured" if data.temps_measured.any() else "unmeasured")
    try:
        names = select(data, fit, fix)
    except ValueError as exc:
        if isinstance(exc, IdentificationError):
            raise
        raise IdentificationError(str(exc)) from None
    check_excitation(data, names, tau)
    warnings = [n for n in pre.notes if n.startswith(("decimated", "truncated"))]
    warnings += structural_warnings(names, bool(data.temps_measured.all()))
    model = WristModel(start)
    p0 = model.p.copy()
    sig_tilt = 0.5 * math.radians(opts.pose_noise_deg)
    sigma = np.array([sig_tilt, sig_tilt] + [opts.temp_noise_C] * 3)
    prob, x0 = _problem(data, model, p0, names, opts, sigma)
    nodes0, stages0 = _initial_trajectory(model, prob, x0, opts.steps_per_sample)
    check_pose_units(data, nodes0[prob.meas_nodes, :2])
    theta0 = np.zeros(len(names))
    total_iter = float(opts.max_iter)

    def progress(it: int) -> None:
        if on_progress is not None:
            on_progress(float(min(it, opts.max_iter)), total_iter)

    sol = solve(prob, theta0, nodes0, stages0, max_iter=opts.max_iter, tol=opts.tol,
                on_iteration=progress)
    nz = len(names) + int(prob.x0_free.sum())
    new_sigma = _noise(prob, sol.nodes, nz)
    if data.temps_measured.any() and not np.allclose(new_sigma / sigma, new_sigma[0] / sigma[0],
                                                     rtol=0.2):
        # relative weights of pose and temperature were off: refit with estimated noise
        prob, _ = _problem(data, model, p0, names, opts, new_sigma)
        sol = solve(prob, sol.theta, sol.nodes, sol.stages, max_iter=opts.max_iter,
                    tol=opts.tol)
        new_sigma = _noise(prob, sol.nodes, nz)
    prob, _ = _problem(data, model, p0, names, opts, new_sigma)

    # ---------------------------------------------------------------- covariance
    p_hat = prob.p_of_theta(sol.theta)
    b = blocks(prob.ode, sol.nodes, sol.stages, prob.U, p_hat, prob.h)
    D = prob.dp_dtheta(sol.theta)
    consider = dict(CONSIDER if opts.consider is None else opts.consider)
    cons_names, D_cons, ranges = consider_columns(p_hat, names, consider, start)
    nth = len(names)
    _, S_n, _, _ = sensitivities(b, np.hstack([D, D_cons]), prob.x0_free, with_affine=False)
    w = (1.0 / prob.sigma)[None, :, None]
    J_all = (S_n[prob.meas_nodes][:, prob.channels, :] * w)[prob.mask()]
    nc = len(cons_names)
    J = np.hstack([J_all[:, :nth], J_all[:, nth + nc:]])
    J_cons = J_all[:, nth:nth + nc]
    n_res = J.shape[0]
    dof = max(1, n_res - J.shape[1])
    cov = np.linalg.pinv(J.T @ J)
    r_hat = prob.residuals(sol.nodes)
    row_sample = np.nonzero(prob.mask())[0]
    nth = len(names)
    cov_th = cov[:nth, :nth]
    sd = np.sqrt(np.maximum(np.diag(cov_th), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_th / np.outer(sd, sd)
    quant = float(stats.t.ppf(0.5 + opts.confidence / 2, dof))
    boot = None
    if opts.bootstrap > 0:
        seg = segment_length(data.n_train, data.dt, tau if opts.segment_s is None
                             else opts.segment_s)
        boot = segment_bootstrap(J, r_hat, row_sample, sol.theta, seg, data.dt,
                                 n_boot=opts.bootstrap, seed=opts.bootstrap_seed,
                                 confidence=opts.confidence)
    shift = consider_sensitivity(J, J_cons, nth)  # (nth, nc): d theta_hat / d consider
    estimates = []
    for j, name in enumerate(names):
        s = par.spec(name)
        th, st = float(sol.theta[j]), float(sd[j])
        idx = list(s.indices)
        val = p_hat[idx]
        st_b = float(boot.std[j]) if boot is not None else st
        shifts = {c: tuple(sorted((float(shift[j, i] * lo), float(shift[j, i] * hi))))
                  for i, (c, (lo, hi)) in enumerate(zip(cons_names, ranges, strict=True))}
        half = quant * max(st, st_b)
        lo_th = th - half + sum(v[0] for v in shifts.values())
        hi_th = th + half + sum(v[1] for v in shifts.values())
        if s.transform is par.Transform.LOG:
            std = val * st
            lo, hi = val * _exp(-quant * st), val * _exp(quant * st)
            me_lo, me_hi = val * _exp(lo_th - th), val * _exp(hi_th - th)
        else:
            std = np.full(val.shape, s.scale * st)
            lo, hi = val - quant * std, val + quant * std
            me_lo, me_hi = val + s.scale * (lo_th - th), val + s.scale * (hi_th - th)
        estimates.append(Estimate(name, s.unit, s.description, tuple(p0[idx].tolist()),
                                  tuple(val.tolist()), tuple(np.asarray(std).tolist()),
                                  tuple(np.asarray(lo).tolist()), tuple(np.asarray(hi).tolist()),
                                  th, st, tuple(np.asarray(me_lo).tolist()),
                                  tuple(np.asarray(me_hi).tolist()), st_b, shifts))

    # ---------------------------------------------------------------- analysis, validation
    ident = analyse(prob, sol, p_hat, CANDIDATES)
    fitted = par.apply(start, names, sol.theta)
    valid = validate(data, start, fitted, x0, sol.nodes[0], opts.steps_per_sample)
    if not sol.converged:
        warnings.append(f"Gauss-Newton did not converge in {sol.iterations} iterations "
                        f"(largest defect {sol.max_defect:.2e}); the estimates are the last "
                        "iterate")
    for e in estimates:
        if e.relative_std > 0.1:
            warnings.append(f"'{e.name}' is poorly identified by this log (relative std "
                            f"{e.relative_std:.0%}); fix it with --fix {e.name} or use a richer "
                            "experiment")
    for i in range(nth):
        for j in range(i + 1, nth):
            if abs(corr[i, j]) > 0.99:
                warnings.append(f"'{names[i]}' and '{names[j]}' are strongly correlated "
                                f"({corr[i, j]:+.3f}): only a combination of them is determined")
    sig_out = {"pose_deg": math.degrees(2 * float(prob.sigma[0]))}
    if data.temps_measured.any():
        sig_out["temperature_C"] = float(prob.sigma[2])
    if boot is not None:
        worst = max(float(boot.std[j] / sd[j]) if sd[j] > 0 else 0.0 for j in range(nth))
        if worst > 3:
            warnings.append(f"the segment bootstrap is {worst:.0f}x wider than the "
                            "Gauss-Newton interval: the residuals are not white, so the "
                            "model's structure misses part of the plant; trust the "
                            "model-error interval, not the 95 % CI")
    held = tuple(c for c in CANDIDATES if c not in names
                 and not any(_group(n) == c for n in names))
    note = str(log.meta.get("temperatures_note", ""))
    if not data.temps_measured.any() and not note:
        note = "unmeasured: the log has no finite temperatures"
    return IdentResult(
        names=names, held=held, estimates=estimates, correlation=corr, params=fitted,
        start=start, identifiability=ident, validation=valid, noise=sig_out,
        temperatures_used=tuple(bool(v) for v in data.temps_measured), dof=dof, solution=sol,
        runtime_s=time.perf_counter() - t_start, data=data, bootstrap=boot,
        preprocessing=pre, pose_source=str(log.meta.get("pose_source", "true")),
        temperatures="measured" if data.temps_measured.any() else "unmeasured",
        temperatures_note=note if meta_T else note, warnings=warnings)
