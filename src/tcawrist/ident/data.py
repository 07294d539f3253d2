"""Identification data from a log: checks that name the problem, tilt measurements, the split.

The pose is compared in the tilt coordinates ``(tx, ty) = sin(theta/2) (cos phi, sin phi)``,
which are regular at ``theta = 0`` (``phi`` is undefined there and jumps by 360°, so it is
never fitted directly). Temperatures are used where the log has them (finite values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tcawrist.sim.result import SimResult

__all__ = ["IdentificationError", "IdentData", "Preprocessing", "prepare", "resample_uniform",
           "decimate", "check_pose_units", "MIN_THERMAL_CONSTANTS", "EXCITATION_W"]

#: The log (training part) must cover this many thermal time constants to fit C_th, lambda.
MIN_THERMAL_CONSTANTS = 3.0
#: A TCA counts as excited when its power varies by at least this much (W).
EXCITATION_W = 0.05
#: Relative spread of the sample period tolerated (rounding of logged times).
DT_TOLERANCE = 1e-3
#: Fewest samples in the training part.
MIN_SAMPLES = 20
#: Decimation never makes the sample period longer than tau / DECIMATION_TAU.
DECIMATION_TAU = 20.0


class IdentificationError(ValueError):
    """The log cannot identify what was asked; the message names the problem and a remedy."""


@dataclass(frozen=True)
class IdentData:
    """One uniformly sampled log, ready for identification (SI units).

    Attributes
    ----------
    t : ndarray (n,)
        Time (s), starting at the log's first sample.
    dt : float
        Sample period (s).
    tilt : ndarray (n, 2)
        Measured tilt coordinates.
    temps : ndarray (n, 3)
        Measured temperatures (°C), NaN where not measured.
    u : ndarray (n, 3)
        Powers (W), row k held from ``t[k]`` to ``t[k+1]``.
    n_train : int
        Samples ``0 .. n_train - 1`` are fitted; the rest is held out for validation.
    source : str
        Where the data came from.
    """

    t: np.ndarray
    dt: float
    tilt: np.ndarray
    temps: np.ndarray
    u: np.ndarray
    n_train: int
    source: str = ""

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.t.size

    @property
    def temps_measured(self) -> np.ndarray:
        """Per TCA: does the training part have temperature measurements?"""
        return np.isfinite(self.temps[: self.n_train]).any(axis=0)

    @property
    def train_duration_s(self) -> float:
        """Length of the fitted part (s)."""
        return (self.n_train - 1) * self.dt


def tilt_of(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Tilt coordinates ``(n, 2)`` of polar poses."""
    s = np.sin(np.asarray(theta) / 2)
    return np.column_stack([s * np.cos(phi), s * np.sin(phi)])


@dataclass(frozen=True)
class Preprocessing:
    """What :func:`prepare` did to a log before fitting (reported with the fit).

    Attributes
    ----------
    rows
        Rows of the log.
    resampled
        Whether the log was put on a uniform grid (jitter or deadline misses).
    period_range_s
        Smallest and largest logged sample period (s).
    missing_periods
        Grid periods with no logged row (deadline misses), filled by the resampling.
    decimation
        Grid periods per fitted sample (1: none).
    notes
        One line per step, for the output.
    """

    rows: int
    resampled: bool = False
    period_range_s: tuple[float, float] = (math.nan, math.nan)
    missing_periods: int = 0
    decimation: int = 1
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"rows": self.rows, "resampled": self.resampled,
                "period_range_s": list(self.period_range_s),
                "missing_periods": self.missing_periods, "decimation": self.decimation,
                "notes": list(self.notes)}


def _period(t: np.ndarray) -> float:
    """The nominal sample period: the median step (the most common one on a rig)."""
    return float(np.median(np.diff(t)))


def resample_uniform(t: np.ndarray, tilt: np.ndarray, temps: np.ndarray, u: np.ndarray,
                     dt: float, max_gap_periods: float, source: str = "log",
                     hold_s: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Put a jittered log with missing rows on the uniform grid ``t0 + k dt``.

    * **Powers** are piecewise constant (row ``j`` is applied from ``t[j]`` until the next
      row): each grid period gets the time-weighted mean of that step function over it,
      which is exactly the logged power where the rows lie on the grid and conserves the
      energy of every period otherwise (the thermal model is linear in the power).
    * **Pose** (tilt coordinates, regular at ``theta = 0``) and **temperatures** are
      interpolated linearly between the logged samples.
    * ``hold_s``: in a rig log a power is held at most this long after its row (the
      device's command watchdog zeroes the outputs 0.5 s after the last command), then
      zero; None holds it until the next row.
    * A gap longer than ``max_gap_periods`` periods is an error: the pose in it is unknown
      (and, without ``hold_s``, the power too).

    Returns
    -------
    t, tilt, temps, u, missing
        The gridded data and the number of grid periods without a logged row.

    Raises
    ------
    IdentificationError
        A gap longer than ``max_gap_periods`` periods.
    """
    steps = np.diff(t)
    worst = int(np.argmax(steps))
    if steps[worst] > max_gap_periods * dt:
        raise IdentificationError(
            f"{source}: a gap of {steps[worst]:.3g} s ({steps[worst] / dt:.1f} sample "
            f"periods of {dt:.4g} s) between rows {worst + 1} and {worst + 2} at t = "
            f"{t[worst]:.6g} s is longer than the {max_gap_periods:g} periods the resampling "
            f"bridges (the power in it is unknown: the device's watchdog may have cut it); "
            f"cut the log there, or allow longer gaps with --max-gap")
    n = int(math.floor((t[-1] - t[0]) / dt + 1e-6)) + 1
    g = t[0] + dt * np.arange(n)
    # cumulative energy of the step function at any time, then per grid period
    hold = math.inf if hold_s is None else float(hold_s)
    E = np.concatenate([np.zeros((1, u.shape[1])),
                        np.cumsum(u[:-1] * np.minimum(steps, hold)[:, None], axis=0)])

    def energy(tq: np.ndarray) -> np.ndarray:
        j = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 1)
        return E[j] + u[j] * np.minimum(tq - t[j], hold)[:, None]

    Eg = energy(g)
    ug = np.empty((n, u.shape[1]))
    ug[:-1] = np.diff(Eg, axis=0) / dt
    ug[-1] = u[-1]
    tilt_g = np.column_stack([np.interp(g, t, tilt[:, i]) for i in range(2)])
    temps_g = np.full((n, temps.shape[1]), np.nan)
    for i in range(temps.shape[1]):
        ok = np.isfinite(temps[:, i])
        if ok.sum() >= 2:
            temps_g[:, i] = np.interp(g, t[ok], temps[ok, i], left=np.nan, right=np.nan)
    occupied = np.unique(np.clip(np.round((t - t[0]) / dt).astype(int), 0, n - 1)).size
    return g, tilt_g, temps_g, ug, n - occupied


def decimate(t: np.ndarray, tilt: np.ndarray, temps: np.ndarray, u: np.ndarray, q: int
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Keep every ``q``-th sample; the power of a kept period is the mean over its ``q``.

    The pose and temperatures are sampled (not averaged: an average would lag), the
    powers averaged over the block they are held for, so the energy of every decimated
    period is kept.
    """
    n = (t.size - 1) // q * q + 1
    u_blocks = u[: n - 1].reshape(-1, q, u.shape[1]).mean(axis=1)
    ud = np.vstack([u_blocks, u[n - 1:n]])
    return t[:n:q], tilt[:n:q], temps[:n:q], ud


def prepare(log: SimResult, holdout: float = 0.3, *, max_power_W: float | None = None,
            max_samples: int | None = None, max_gap_periods: float = 4.0,
            time_constant_s: float | None = None, hold_s: float | None = None
            ) -> tuple[IdentData, Preprocessing]:
    """Check a log, put it on a uniform grid, bound its size and split it.

    Parameters
    ----------
    log
        A log as returned by :func:`tcawrist.ident.logs.read_ident_log` or
        :func:`tcawrist.sim.read_log` (which reject missing columns, NaN rows and
        non-increasing time).
    holdout
        Fraction of the samples, at the end, kept for validation (0 <= holdout < 0.9).
    max_power_W
        The channel's largest possible power (``V^2/R``); a power above it is a spike or a
        unit slip and an error.
    max_samples
        Memory bound: a longer log is decimated (see :func:`decimate`) to at most this many
        samples, with a note.
    max_gap_periods
        Longest gap (in sample periods) the resampling bridges.
    time_constant_s
        Thermal time constant of the start model, to warn when decimation comes close to it.
    hold_s
        Longest time a logged power is held in a gap (see :func:`resample_uniform`).

    Returns
    -------
    IdentData, Preprocessing

    Raises
    ------
    IdentificationError
        Too few samples, negative or impossible powers, a gap too long to bridge, a bad
        ``holdout``.
    """
    src = str(log.meta.get("source", "log"))
    if not 0.0 <= holdout < 0.9:
        raise IdentificationError(f"holdout: the held-out fraction must be in [0, 0.9), "
                                  f"got {holdout}")
    t = np.asarray(log.t, dtype=float)
    if t.size < MIN_SAMPLES:
        raise IdentificationError(f"{src}: too short: {t.size} samples; identification needs "
                                  f"at least {MIN_SAMPLES} fitted samples")
    u = np.array(log.u, dtype=float)
    if np.any(u < 0):
        row = int(np.argmax(np.any(u < 0, axis=1)))
        raise IdentificationError(f"{src}: negative power at data row {row + 1}; a TCA can "
                                  "only be heated (P >= 0 W)")
    if max_power_W is not None and np.any(u > 1.05 * max_power_W):
        row = int(np.argmax(np.any(u > 1.05 * max_power_W, axis=1)))
        ch = int(np.argmax(u[row]))
        v = float(u[row, ch])
        guess = ("a glitch in the log (a spike)" if np.mean(u > 1.05 * max_power_W) < 0.01
                 else "powers in mW or duty in counts rather than W")
        raise IdentificationError(
            f"{src}: P{ch + 1}_W = {v:.4g} W at data row {row + 1} is above the "
            f"{max_power_W:.3g} W a channel can deliver (V^2/R of the start parameters); "
            f"looks like {guess}: fix or cut those rows")
    tilt = tilt_of(log.theta, log.phi)
    temps = np.array(log.temperatures, dtype=float)
    steps = np.diff(t)
    dt = _period(t)
    notes: list[str] = []
    resampled, missing = False, 0
    if np.abs(steps - dt).max() > DT_TOLERANCE * dt:
        t, tilt, temps, u, missing = resample_uniform(t, tilt, temps, u, dt, max_gap_periods,
                                                      src, hold_s)
        resampled = True
        held = ("" if hold_s is None else
                f", each held at most {hold_s:g} s (the device's command watchdog)")
        notes.append(f"resampled to a uniform {dt:.4g} s grid: logged periods ranged "
                     f"{steps.min():.4g} .. {steps.max():.4g} s, {missing} missing period(s) "
                     f"filled (powers: time-weighted mean of the applied step function{held}; "
                     f"pose: linear interpolation)")
    q = 1
    if max_samples is not None and t.size > max_samples:
        # decimate, but never coarser than a twentieth of the thermal time constant (the
        # fit must still resolve it); if the log is still too long, fit its first part
        q = int(math.ceil((t.size - 1) / (max_samples - 1)))
        if time_constant_s is not None:
            q = max(1, min(q, int(time_constant_s / (DECIMATION_TAU * dt))))
        n_before = t.size
        if q > 1:
            t, tilt, temps, u = decimate(t, tilt, temps, u, q)
            notes.append(f"decimated by {q} to bound memory (period {q * dt:.4g} s, "
                         f"{t.size} of {n_before} samples kept): powers averaged over each "
                         f"{q} periods, pose sampled")
        if t.size > max_samples:
            keep = max_samples
            notes.append(f"truncated to bound memory: fitting and validating on the first "
                         f"{(keep - 1) * q * dt:.0f} s of {t[-1] - t[0]:.0f} s ({keep} samples "
                         f"at {q * dt:.4g} s; raise --max-samples to use more)")
            t, tilt, temps, u = t[:keep], tilt[:keep], temps[:keep], u[:keep]
        dt = q * dt
    n_train = int(math.floor((1.0 - holdout) * t.size + 1e-9))
    if n_train < MIN_SAMPLES:
        raise IdentificationError(f"{src}: too short: only {n_train} samples remain to fit after "
                                  f"holding out {holdout:.0%}; need at least {MIN_SAMPLES}")
    data = IdentData(t=t - t[0], dt=dt, tilt=tilt, temps=temps, u=u, n_train=n_train,
                     source=src)
    pre = Preprocessing(rows=int(log.t.size), resampled=resampled,
                        period_range_s=(float(steps.min()), float(steps.max())),
                        missing_periods=int(missing), decimation=q, notes=tuple(notes))
    return data, pre


def check_excitation(data: IdentData, names: tuple[str, ...],
                     thermal_time_constant_s: float) -> None:
    """Reject fits the training data cannot support.

    Parameters
    ----------
    data
        The prepared log.
    names
        Parameters to fit.
    thermal_time_constant_s
        ``C_th / lambda`` of the start parameters (s).

    Raises
    ------
    IdentificationError
        A TCA whose parameters are fitted is never excited, or the log is shorter than
        :data:`MIN_THERMAL_CONSTANTS` thermal time constants while ``C_th``/``lambda`` are
        fitted.
    """
    u = data.u[: data.n_train]
    span = u.max(axis=0) - u.min(axis=0)
    idle = [i + 1 for i in range(3) if span[i] < EXCITATION_W]
    for name in names:
        group, tca = (name[:-1], int(name[-1])) if name[-1] in "123" else (name, None)
        if group not in ("k", "b", "c", "C_th", "lam"):
            continue
        hit = [tca] if tca is not None else idle
        hit = [i for i in hit if i in idle]
        if hit:
            i = hit[0]
            excited = [j for j in (1, 2, 3) if j not in idle]
            hint = (f"fit per-TCA parameters of the excited TCA(s) instead, e.g. --fit "
                    f"{','.join(f'{group}{j}' for j in excited)}" if excited and tca is None
                    else "drive it with a varying power in the experiment")
            raise IdentificationError(
                f"{data.source}: no excitation of TCA {i}: its power P{i} stays within "
                f"{span[i - 1]:.3g} W (< {EXCITATION_W} W) over the fitted part, so '{name}' "
                f"cannot be identified for it; {hint}")
    if any(n.startswith(("C_th", "lam")) for n in names):
        need = MIN_THERMAL_CONSTANTS * thermal_time_constant_s
        if data.train_duration_s < need:
            raise IdentificationError(
                f"{data.source}: too short to identify the thermal parameters: the fitted part "
                f"lasts {data.train_duration_s:.1f} s but C_th and lambda need at least "
                f"{MIN_THERMAL_CONSTANTS:g} thermal time constants ({MIN_THERMAL_CONSTANTS:g} x "
                f"{thermal_time_constant_s:.1f} s = {need:.0f} s); record a longer log, or fix "
                f"them with --fix C_th,lam")


def check_pose_units(data: IdentData, predicted_tilt: np.ndarray) -> None:
    """Refuse a log whose ``*_deg`` pose columns hold radians.

    Compares the measured tilt with the start model's prediction under the logged powers:
    a measured pose about 57.3 times smaller than predicted (radians read as degrees) is
    an error that names the slip; a plain model error (a wrong start gain) is not.

    Raises
    ------
    IdentificationError
        The pose looks like radians.
    """
    k = data.n_train
    meas = float(np.sqrt(np.mean(np.sum((data.tilt[:k] - data.tilt[0]) ** 2, axis=1))))
    pred = float(np.sqrt(np.mean(np.sum((predicted_tilt[:k] - predicted_tilt[0]) ** 2,
                                        axis=1))))
    if pred <= 0 or meas <= 0:
        return
    ratio = pred / meas
    dm = (data.tilt[:k] - data.tilt[0]).ravel()
    dp = (predicted_tilt[:k] - predicted_tilt[0]).ravel()
    follows = float(dm @ dp) / max(float(np.linalg.norm(dm) * np.linalg.norm(dp)), 1e-300)
    # the measured motion has the predicted shape, only ~57 times smaller (an idle wrist,
    # whose pose is noise, does not correlate with the prediction); or phi in radians too:
    # every direction within 0 .. 2 pi "degrees" while the prediction sweeps around
    phi_m = np.mod(np.arctan2(data.tilt[:k, 1], data.tilt[:k, 0]), 2 * math.pi)
    phi_p = np.mod(np.arctan2(predicted_tilt[:k, 1], predicted_tilt[:k, 0]), 2 * math.pi)
    phi_rad = (float(phi_m.max()) <= math.radians(2 * math.pi) * 1.001
               and float(np.ptp(phi_p)) > 1.0)
    if 180 / math.pi / 3 < ratio < 180 / math.pi * 3 and (follows > 0.5 or phi_rad):
        theta_max = math.degrees(2 * math.asin(min(1.0, float(np.max(np.hypot(*data.tilt.T))))))
        raise IdentificationError(
            f"{data.source}: the logged pose moves {ratio:.0f} times less than the start "
            f"model predicts for these powers (theta reaches only {theta_max:.3g} 'degrees'): "
            f"the *_deg columns look like radians (x 57.3); convert them to degrees")
