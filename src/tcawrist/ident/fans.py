"""Identification of the fan gain from a log of fan steps (docs/fans.md).

The rest of the thermal model (``lambda_0``, ``C_th``, ``T_amb`` per channel, the fan's
spin-up time constant and placement) is taken as known, from the still-air identification
(:mod:`tcawrist.ident.fit`) and a tachometer or data sheet. The log holds the measured TCA
temperatures under held heater powers and fan duties; this slice fits the fan gain
``g_max`` (and optionally the exponent ``m``) by output error: the fan-aware open-loop
simulation (:func:`tcawrist.model.fan.simulate_thermal`) from fitted initial temperatures,
compared with every logged temperature. Output error is unbiased under white measurement
noise, where an equation-error (one-step) fit would not be.

The interval is the linearised one, ``theta +- z sqrt(diag(s^2 (J^T J)^-1))`` with
``s^2`` the residual variance: valid for small, white, Gaussian measurement noise.

**From the pose alone** (:func:`fit_fan_gain_pose`; a rig measures no temperature). The
mechanics settle in ~0.1 s and the temperatures in tens of seconds, so the logged pose is
the static equilibrium of the three temperatures (:mod:`tcawrist.model.statics`) to well
within the IMU noise. The fit simulates the temperatures under the logged heater powers
and fan duties (:func:`~tcawrist.model.fan.simulate_thermal`, from thermal rest) and maps
them through the model's static map to the top view ``theta (cos phi, sin phi)``. The
pose determines the fan gain because a fan changes the temperature rise ``P / (lambda_0
(1 + g))`` that the bend follows, at unequal heater powers (equal powers keep the wrist
straight: the pose sees nothing). Two nuisance parameters keep ``g`` unbiased by what the
passive identification left: a heat-force scale ``kappa`` (the bend is linear in
``c_i dT_i``, so ``kappa`` is the error of ``c`` or of the still-air gain, pinned by the
fan-off segments) and a constant top-view offset (IMU mounting, rest-pose spread).
``C_th / lambda_0`` is held (the passive time constant, identified first).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import norm

from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep
from tcawrist.params import FAN_EXPONENT_RANGE, MAX_FAN_GAIN

M_LO, M_HI = FAN_EXPONENT_RANGE

if TYPE_CHECKING:
    from tcawrist.params import WristParams

__all__ = ["FanGainFit", "FanPoseFit", "fan_step_inputs", "fit_fan_gain",
           "fit_fan_gain_pose", "static_top_view", "FanFitError", "FAN_PARAMETERS",
           "FanLog", "read_fan_log", "FanIdentification", "identify_fans"]


@dataclass(frozen=True)
class FanGainFit:
    """Fitted fan parameters with their intervals.

    Attributes
    ----------
    max_gain : float
        ``g_max`` (dimensionless).
    max_gain_interval : tuple of float
        Its interval at ``level``.
    exponent : float
        ``m`` (fitted, or the prior's when not fitted).
    exponent_interval : tuple of float or None
        Its interval; None when ``m`` was held.
    initial_temperature_C : ndarray (3,)
        Fitted initial temperatures (°C).
    rms_K : float
        RMS output error (K).
    level : float
        Confidence level of the intervals.
    n_samples : int
        Number of temperature samples fitted.
    """

    max_gain: float
    max_gain_interval: tuple[float, float]
    exponent: float
    exponent_interval: tuple[float, float] | None
    initial_temperature_C: np.ndarray
    rms_K: float
    level: float
    n_samples: int

    def contains(self, max_gain: float) -> bool:
        """Whether ``max_gain`` lies in the fitted interval."""
        lo, hi = self.max_gain_interval
        return lo <= max_gain <= hi


def fan_step_inputs(n_fans: int, h: float, power_W: Any, duties: tuple[float, ...] = (
        0.3, 0.6, 1.0), warm_s: float = 60.0, on_s: float = 30.0, off_s: float = 30.0,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """A fan-step experiment: heaters held at ``power_W`` throughout; after ``warm_s`` the
    fans step to each duty for ``on_s`` and back to 0 for ``off_s``.

    Several duties make the exponent identifiable; one duty identifies ``g_max`` only
    (with ``m`` held). Returns heater powers (K, 3) in W and fan duties (K, n_fans).
    """
    seg = [np.zeros(round(warm_s / h))]
    for d in duties:
        seg += [np.full(round(on_s / h), float(d)), np.zeros(round(off_s / h))]
    v = np.concatenate(seg)
    P = np.broadcast_to(np.asarray(power_W, float), (v.size, 3)).copy()
    return P, np.repeat(v[:, None], n_fans, axis=1)


def fit_fan_gain(T_meas: Any, P: Any, v: Any, step: ThermalStep, prior: FanModel,
                 fit_exponent: bool = False, level: float = 0.95) -> FanGainFit:
    """Fit ``g_max`` (and ``m``) to logged temperatures under held powers and fan duties.

    Parameters
    ----------
    T_meas : array_like (K+1, 3)
        Measured temperatures at the step instants (°C).
    P : array_like (K, 3)
        Heater powers held over each step (W).
    v : array_like (K, count)
        Fan duties held over each step (fans at rest before the log).
    step : ThermalStep
        Still-air thermal constants and the log's step ``h``.
    prior : FanModel
        Placement, spin-up and power (held), and the initial guess of ``g_max`` and ``m``.
    fit_exponent : bool
        Fit ``m`` as well (needs steps at several duties).
    level : float
        Confidence level of the intervals.

    Returns
    -------
    FanGainFit
    """
    T_meas = np.asarray(T_meas, float)
    n_th = 2 if fit_exponent else 1

    def model_of(x: np.ndarray) -> FanModel:
        return replace(prior, max_gain=float(x[0]),
                       exponent=float(x[1]) if fit_exponent else prior.exponent)

    def residual(x: np.ndarray) -> np.ndarray:
        run = simulate_thermal(step, model_of(x), P, v, x[n_th:])
        return (run.T - T_meas).ravel()

    x0 = np.concatenate([[max(prior.max_gain, 0.1)], [prior.exponent] if fit_exponent else [],
                         T_meas[0]])
    lo = np.concatenate([[0.0], [M_LO] if fit_exponent else [], np.full(3, -np.inf)])
    hi = np.concatenate([[MAX_FAN_GAIN], [M_HI] if fit_exponent else [], np.full(3, np.inf)])
    res = least_squares(residual, x0, bounds=(lo, hi), x_scale="jac", method="trf")
    r = res.fun
    dof = max(r.size - res.x.size, 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(res.jac.T @ res.jac)
    z = float(norm.ppf(0.5 + level / 2))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    g, m = float(res.x[0]), float(res.x[1]) if fit_exponent else prior.exponent
    return FanGainFit(
        max_gain=g, max_gain_interval=(g - z * float(sd[0]), g + z * float(sd[0])), exponent=m,
        exponent_interval=(m - z * float(sd[1]), m + z * float(sd[1])) if fit_exponent else None,
        initial_temperature_C=res.x[n_th:].copy(), rms_K=float(np.sqrt(np.mean(r * r))),
        level=level, n_samples=int(r.size))


class FanFitError(ValueError):
    """A fan-step log that cannot identify the fan gain; the message names the fix."""


@dataclass(frozen=True)
class FanPoseFit:
    """Fan gain fitted to a pose log through the static map, with intervals.

    Attributes
    ----------
    max_gain, max_gain_interval
        ``g_max`` and its interval at ``level``.
    exponent, exponent_interval
        ``m`` (fitted, or the prior's) and its interval (None when held).
    heat_scale
        The fitted nuisance ``kappa`` on the temperature rise seen by the statics (1: the
        passive identification's heat force was right).
    offset_rad
        The fitted constant top-view offset (2,), rad.
    rms_rad
        RMS top-view residual (rad, per component).
    level
        Confidence level of the intervals.
    n_samples
        Pose samples fitted.
    """

    max_gain: float
    max_gain_interval: tuple[float, float]
    exponent: float
    exponent_interval: tuple[float, float] | None
    heat_scale: float
    offset_rad: np.ndarray
    rms_rad: float
    level: float
    n_samples: int

    def contains(self, max_gain: float) -> bool:
        """Whether ``max_gain`` lies in the fitted interval."""
        lo, hi = self.max_gain_interval
        return lo <= max_gain <= hi


TopView = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def static_top_view(model: Any) -> TopView:
    """The static map of a (derived-variant) :class:`~tcawrist.model.WristModel`:
    temperatures (3,) in °C -> top view ``theta (cos phi, sin phi)`` (2,) in rad and its
    Jacobian (2, 3) (:func:`tcawrist.model.statics.static_function`)."""
    from tcawrist.model.compiled import BufferedFunction
    from tcawrist.model.statics import check_model, static_function

    check_model(model)
    f = BufferedFunction(static_function(1))
    p = np.asarray(model.p, float)

    def top_view(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, z, dz = f(np.asarray(T, float), p)
        return z.ravel().copy(), np.array(dz, float).reshape(2, 3)

    return top_view


def fit_fan_gain_pose(z_meas: Any, P: Any, v: Any, step: ThermalStep, prior: FanModel,
                      top_view: TopView, fit_exponent: bool = False, level: float = 0.95,
                      T0: Any | None = None) -> FanPoseFit:
    """Fit ``g_max`` (and ``m``) to a logged top view under held powers and fan duties.

    Output error through the static map (module docstring): residuals
    ``z(T_amb + kappa (T_k(g, m) - T_amb)) + offset - z_meas,k`` over every sample, with
    ``kappa`` and the offset as nuisance parameters; the exact derivative of the static
    map times a forward difference of the thermal run in ``g`` (and ``m``).

    Parameters
    ----------
    z_meas : array_like (K+1, 2)
        Measured top view ``theta (cos phi, sin phi)`` at the step instants (rad).
    P : array_like (K, 3)
        Heater powers held over each step (W).
    v : array_like (K, count)
        Fan duties held over each step (fans at rest before the log).
    step : ThermalStep
        Still-air thermal constants and the log's step ``h``.
    prior : FanModel
        Placement, spin-up and power (held), and the initial guess of ``g_max`` and ``m``.
    top_view : callable
        The static map, e.g. :func:`static_top_view` of the passively identified model.
    fit_exponent : bool
        Fit ``m`` as well (needs steps at several duties).
    level : float
        Confidence level of the intervals.
    T0 : array_like (3,), optional
        Temperatures at the first sample (°C); default: ambient (a log from thermal rest).

    Returns
    -------
    FanPoseFit

    Raises
    ------
    FanFitError
        No fan step in the log, or a pose that does not see the fans (equal heater powers).
    """
    z_meas = np.asarray(z_meas, float)
    P = np.atleast_2d(np.asarray(P, float))
    V = np.asarray(v, float).reshape(P.shape[0], -1)
    if z_meas.shape != (P.shape[0] + 1, 2):
        raise FanFitError(f"fit_fan_gain_pose: {z_meas.shape[0]} pose samples for "
                          f"{P.shape[0]} steps; give one more sample than steps")
    if float(np.ptp(V)) < 0.05:
        raise FanFitError("no fan step in the log (the fan duties vary by less than 0.05); "
                          "record a log with fan steps (tcawrist.ident.fans.fan_step_inputs)")
    amb = step.ambient
    T_start = np.full(3, amb) if T0 is None else np.asarray(T0, float)
    n_th = 2 if fit_exponent else 1

    def model_of(x: np.ndarray) -> FanModel:
        return replace(prior, max_gain=float(x[0]),
                       exponent=float(x[1]) if fit_exponent else prior.exponent)

    cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def temps(th: np.ndarray) -> np.ndarray:
        return simulate_thermal(step, model_of(th), P, V, T_start).T

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            T = temps(x[:n_th])
            Te = amb + x[n_th] * (T - amb)
            zs, dzs = zip(*(top_view(t) for t in Te), strict=True)
            cache[key] = (T, np.asarray(zs), np.asarray(dzs))
        return cache[key]

    def residual(x: np.ndarray) -> np.ndarray:
        _, z, _ = evaluate(x)
        return (z + x[n_th + 1:n_th + 3] - z_meas).ravel()

    def jacobian(x: np.ndarray) -> np.ndarray:
        T, _, dz = evaluate(x)
        n = z_meas.shape[0]
        J = np.zeros((2 * n, x.size))
        for j in range(n_th):
            dx = 1e-6 * max(1.0, abs(x[j]))
            xp = x[:n_th].copy()
            xp[j] += dx
            dT = x[n_th] * (temps(xp) - T) / dx
            J[:, j] = np.einsum("kij,kj->ki", dz, dT).ravel()
        J[:, n_th] = np.einsum("kij,kj->ki", dz, T - amb).ravel()
        J[0::2, n_th + 1] = 1.0
        J[1::2, n_th + 2] = 1.0
        return J

    x0 = np.concatenate([[max(prior.max_gain, 0.1)], [prior.exponent] if fit_exponent else [],
                         [1.0], z_meas[0] - top_view(T_start)[0]])
    lo = np.concatenate([[0.0], [M_LO] if fit_exponent else [], [0.2], [-np.inf, -np.inf]])
    hi = np.concatenate([[MAX_FAN_GAIN], [M_HI] if fit_exponent else [], [5.0],
                         [np.inf, np.inf]])
    J0 = jacobian(x0)
    if float(np.linalg.norm(J0[:, 0])) < 1e-9 * max(1.0, float(np.linalg.norm(J0))):
        raise FanFitError("the pose does not see the fans: with the heaters at equal powers "
                          "the wrist stays straight whatever the fans do; hold the heaters "
                          "at unequal powers (e.g. 1, 1.5 and 2 W)")
    res = least_squares(residual, x0, jac=jacobian, bounds=(lo, hi), x_scale="jac",
                        method="trf")
    r = res.fun
    dof = max(r.size - res.x.size, 1)
    s2 = float(r @ r) / dof
    J = jacobian(res.x)
    cov = s2 * np.linalg.pinv(J.T @ J)
    zq = float(norm.ppf(0.5 + level / 2))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    g = float(res.x[0])
    m = float(res.x[1]) if fit_exponent else prior.exponent
    return FanPoseFit(
        max_gain=g, max_gain_interval=(g - zq * float(sd[0]), g + zq * float(sd[0])),
        exponent=m,
        exponent_interval=(m - zq * float(sd[1]), m + zq * float(sd[1])) if fit_exponent
        else None,
        heat_scale=float(res.x[n_th]), offset_rad=res.x[n_th + 1:n_th + 3].copy(),
        rms_rad=float(np.sqrt(np.mean(r * r))), level=level, n_samples=int(z_meas.shape[0]))


# ----------------------------------------------------------------------- from a log file
#: The names ``tcawrist identify --fit`` takes for the fan: ``[fan] max_gain`` and
#: ``[fan] exponent``.
FAN_PARAMETERS = ("fan_gain", "fan_exponent")


@dataclass(frozen=True, eq=False)
class FanLog:
    """What a fan-step log holds for the fan fit (SI units).

    Attributes
    ----------
    t : ndarray (n,)
        Time (s).
    top_view : ndarray (n, 2)
        Pose as ``theta (cos phi, sin phi)`` (rad), measured where the log has it.
    temperatures : ndarray (n, 3) or None
        Measured temperatures (°C); None where the log measured none.
    powers : ndarray (n, 3)
        Heater powers applied from ``t[k]`` on (W).
    duties : ndarray (n, n_fans)
        Fan duties applied from ``t[k]`` on (0..1).
    meta : dict
        ``source``, ``pose_source``, ``temperatures`` and ``temperatures_note`` (as
        :func:`tcawrist.ident.logs.read_ident_log` says).
    """

    t: np.ndarray
    top_view: np.ndarray
    temperatures: np.ndarray | None
    powers: np.ndarray
    duties: np.ndarray
    meta: dict[str, Any]


def read_fan_log(path: str | Path, pose: Any = "auto") -> FanLog:
    """Read a log of fan steps: the columns of :func:`~tcawrist.ident.logs.read_ident_log`
    (time, pose, temperatures where measured, powers) and the applied fan duties
    ``fan1_duty ...`` (the log schema, :mod:`tcawrist.sim.result`).

    Raises
    ------
    LogError
        As :func:`read_ident_log`; also no fan duty column, a duty that is not a finite
        number in [0, 1].
    """
    from tcawrist.ident.logs import _batches, _header, read_ident_log
    from tcawrist.sim.result import LogError, fan_columns

    path = Path(path)
    res = read_ident_log(path, pose)
    header = _header(path)
    n = 0
    while fan_columns(n + 1, requested=False)[-1] in header:
        n += 1
    cols = fan_columns(n, requested=False)
    if not cols:
        raise LogError(f"{path}: no fan duty columns (fan1_duty ...): a log of fan steps "
                       f"records the duties the fans ran at (a plant with a [fan] section "
                       f"logs them)")
    parts: dict[str, list[np.ndarray]] = {c: [] for c in cols}
    for batch, _ in _batches(path, cols, float(path.stat().st_size)):
        for c in cols:
            parts[c].append(batch.column(c).to_numpy(zero_copy_only=False).astype(float))
    V = np.column_stack([np.concatenate(parts[c]) for c in cols])
    if V.shape[0] != res.t.size:
        raise LogError(f"{path}: {V.shape[0]} rows of fan duties for {res.t.size} rows of "
                       f"pose and power")
    bad = ~(np.isfinite(V) & (V >= 0.0) & (V <= 1.0))
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise LogError(f"{path}: {cols[col]} at data row {row + 1} is {V[row, col]!r}, not "
                       f"a duty in [0, 1]")
    th, ph = res.x[:, 0], res.x[:, 1]
    z = np.column_stack([th * np.cos(ph), th * np.sin(ph)])
    T = res.x[:, 4:7] if res.meta.get("temperatures") == "measured" else None
    meta = {k: res.meta[k] for k in ("source", "pose_source", "temperatures",
                                     "temperatures_note") if k in res.meta}
    return FanLog(res.t.copy(), z, None if T is None else T.copy(), res.u.copy(), V, meta)


@dataclass(frozen=True, eq=False)
class FanIdentification:
    """The fan fit of one log: what was fitted, how, and how well it predicts.

    Attributes
    ----------
    method : str
        ``"temperatures"`` (measured temperatures, :func:`fit_fan_gain`) or ``"pose"``
        (the pose through the static map, :func:`fit_fan_gain_pose`).
    names : tuple of str
        Fitted names (:data:`FAN_PARAMETERS`).
    fit : FanGainFit or FanPoseFit
        The estimates and their intervals.
    params : WristParams
        The start set with its ``[fan]`` section's fitted values.
    t : ndarray (n,)
        Time (s).
    measured, predicted_start, predicted_fitted : ndarray (n, 3) or (n, 2)
        The fitted signal (°C, or the top view in rad), measured and predicted by the start
        and the fitted fan from the same initial state.
    rmse_start, rmse_fitted : float
        Their RMS errors (K, or rad per top-view component).
    warnings : tuple of str
        Weak intervals, a heat-force scale far from 1.
    """

    method: str
    names: tuple[str, ...]
    fit: FanGainFit | FanPoseFit
    params: WristParams
    t: np.ndarray
    measured: np.ndarray
    predicted_start: np.ndarray
    predicted_fitted: np.ndarray
    rmse_start: float
    rmse_fitted: float
    warnings: tuple[str, ...]

    @property
    def unit(self) -> str:
        """Unit of the fitted signal and its RMSE (``K`` or ``rad``)."""
        return "K" if self.method == "temperatures" else "rad"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report (intervals at the fit's level)."""
        f = self.fit
        out: dict[str, Any] = {
            "method": self.method, "fitted": list(self.names), "level": f.level,
            "max_gain": f.max_gain, "max_gain_interval": list(f.max_gain_interval),
            "exponent": f.exponent,
            "exponent_interval": None if f.exponent_interval is None
            else list(f.exponent_interval),
            "n_samples": f.n_samples, "rmse_unit": self.unit,
            "rmse_start": self.rmse_start, "rmse_fitted": self.rmse_fitted,
            "warnings": list(self.warnings)}
        if isinstance(f, FanPoseFit):
            out.update({"heat_scale": f.heat_scale,
                        "offset_deg": np.degrees(f.offset_rad).tolist(),
                        "rms_deg": float(np.degrees(f.rms_rad))})
        else:
            out.update({"initial_temperature_C": f.initial_temperature_C.tolist(),
                        "rms_K": f.rms_K})
        return out


def identify_fans(log: FanLog, start: WristParams, names: Any, level: float = 0.95,
                  model: Any | None = None) -> FanIdentification:
    """Fit the fan gain (and exponent) of ``start``'s ``[fan]`` section to a fan-step log.

    From the measured temperatures where the log has them in full, else from the pose
    through the static map of ``start`` (``model``: its :class:`~tcawrist.model.WristModel`
    when the caller has it). Everything else of ``start`` is held: identify the still-air
    constants first, from a log without fan steps.

    Raises
    ------
    FanFitError
        ``start`` has no ``[fan]`` section, the log's fan count differs from it, an unknown
        name, an unevenly sampled log, ``fan_exponent`` without steps at two duties, or
        what :func:`fit_fan_gain` / :func:`fit_fan_gain_pose` refuse.
    """
    names = tuple(dict.fromkeys(str(n).strip() for n in names))
    bad = [n for n in names if n not in FAN_PARAMETERS]
    if bad or "fan_gain" not in names:
        raise FanFitError(f"--fit: the fan fit takes {', '.join(FAN_PARAMETERS)} (fan_gain "
                          f"always), got {', '.join(names)}")
    prior = FanModel.of(start)
    if prior is None:
        raise FanFitError(f"--params: '{start.name}' has no [fan] section; add one with the "
                          f"fans' placement and spin-up time (docs/fans.md): the fit starts "
                          f"from its max_gain and holds the rest")
    nf = log.duties.shape[1]
    if nf != prior.count:
        raise FanFitError(f"the log has {nf} fan duty column(s), the [fan] section of "
                          f"'{start.name}' has {prior.count} fan(s) "
                          f"({prior.placement.value}); use a start set of the same placement")
    t = log.t
    if t.size < 21:
        raise FanFitError(f"the log has {t.size} samples; a fan step needs a few thermal "
                          f"time constants of samples")
    dt = np.diff(t)
    h = float(np.median(dt))
    if np.max(np.abs(dt - h)) > 1e-3 * h:
        raise FanFitError(f"the fan fit needs a uniformly sampled log (steps of {h:g} s "
                          f"vary by up to {float(np.max(np.abs(dt - h))):.3g} s); resample it")
    fit_m = "fan_exponent" in names
    V = log.duties[:-1]
    if fit_m and np.unique(np.round(V[V > 0.02], 3)).size < 2:
        raise FanFitError("fan_exponent needs fan steps at two or more duties (one duty "
                          "identifies fan_gain only); fit --fit fan_gain")
    P = log.powers[:-1]
    step = ThermalStep.of(start, h)
    warnings: list[str] = []
    if log.temperatures is not None and np.all(np.isfinite(log.temperatures)):
        method = "temperatures"
        fit: FanGainFit | FanPoseFit = fit_fan_gain(log.temperatures, P, V, step, prior,
                                                    fit_exponent=fit_m, level=level)
        fitted = replace(prior, max_gain=fit.max_gain, exponent=fit.exponent)
        T0 = fit.initial_temperature_C
        measured = log.temperatures
        pred_start = simulate_thermal(step, prior, P, V, log.temperatures[0]).T
        pred_fit = simulate_thermal(step, fitted, P, V, T0).T
    else:
        from tcawrist.model import WristModel

        method = "pose"
        tv = static_top_view(WristModel(start) if model is None else model)
        fit = fit_fan_gain_pose(log.top_view, P, V, step, prior, tv, fit_exponent=fit_m,
                                level=level)
        fitted = replace(prior, max_gain=fit.max_gain, exponent=fit.exponent)
        amb = step.ambient
        T_start = simulate_thermal(step, prior, P, V, [amb] * 3).T
        T_fit = simulate_thermal(step, fitted, P, V, [amb] * 3).T
        measured = log.top_view
        pred_start = np.array([tv(x)[0] for x in T_start])
        pred_fit = (np.array([tv(amb + fit.heat_scale * (x - amb))[0] for x in T_fit])
                    + fit.offset_rad)
        if abs(fit.heat_scale - 1.0) > 0.1:
            warnings.append(f"the pose needed a heat-force scale of {fit.heat_scale:.3f}: "
                            f"the still-air identification of '{start.name}' is "
                            f"{100 * abs(fit.heat_scale - 1):.0f} % off; identify c first "
                            f"from a log without fan steps")
    lo, hi = fit.max_gain_interval
    if fit.max_gain > 0 and (hi - lo) / 2 > 0.1 * fit.max_gain:
        half = 100 * (hi - lo) / 2 / fit.max_gain
        warnings.append(f"fan_gain is poorly determined (+- {half:.0f} % at {100 * level:g} "
                        f"%): record longer fan steps or steps at full duty")
    params = start.replace(fan={"max_gain": float(fit.max_gain),
                                "exponent": float(fit.exponent)})

    def rms(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean((a - measured) ** 2)))

    return FanIdentification(method, names, fit, params, t.copy(), measured, pred_start,
                             pred_fit, rms(pred_start), rms(pred_fit), tuple(warnings))
