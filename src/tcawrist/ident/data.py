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

__all__ = ["IdentificationError", "IdentData", "prepare", "MIN_THERMAL_CONSTANTS",
           "EXCITATION_W"]

#: The log (training part) must cover this many thermal time constants to fit C_th, lambda.
MIN_THERMAL_CONSTANTS = 3.0
#: A TCA counts as excited when its power varies by at least this much (W).
EXCITATION_W = 0.05
#: Relative spread of the sample period tolerated (rounding of logged times).
DT_TOLERANCE = 1e-3
#: Fewest samples in the training part.
MIN_SAMPLES = 20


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


def prepare(log: SimResult, holdout: float = 0.3) -> IdentData:
    """Check a log's sampling and split it into a fitted and a held-out part.

    Parameters
    ----------
    log
        A log as returned by :func:`tcawrist.sim.read_log` (which already rejects missing
        columns, NaN rows and non-increasing time).
    holdout
        Fraction of the samples, at the end, kept for validation (0 <= holdout < 0.9).

    Raises
    ------
    IdentificationError
        Non-uniform sampling, too few samples, negative powers, or a bad ``holdout``.
    """
    src = str(log.meta.get("source", "log"))
    if not 0.0 <= holdout < 0.9:
        raise IdentificationError(f"holdout: the held-out fraction must be in [0, 0.9), "
                                  f"got {holdout}")
    t = np.asarray(log.t, dtype=float)
    if t.size < MIN_SAMPLES:
        raise IdentificationError(f"{src}: too short: {t.size} samples; identification needs "
                                  f"at least {MIN_SAMPLES} fitted samples")
    steps = np.diff(t)
    dt = float(np.median(steps))
    dev = np.abs(steps - dt)
    if dev.max() > DT_TOLERANCE * dt:
        i = int(np.argmax(dev))
        raise IdentificationError(
            f"{src}: non-uniform sampling: the median sample period is {dt:.6g} s but row "
            f"{i + 2} follows row {i + 1} after {steps[i]:.6g} s (periods range "
            f"{steps.min():.6g} to {steps.max():.6g} s); the identification assumes a "
            f"constant period with the power held over it: resample the log to a uniform grid")
    if np.any(log.u < 0):
        row = int(np.argmax(np.any(log.u < 0, axis=1)))
        raise IdentificationError(f"{src}: negative power at data row {row + 1}; a TCA can "
                                  "only be heated (P >= 0 W)")
    n_train = int(math.floor((1.0 - holdout) * t.size + 1e-9))
    if n_train < MIN_SAMPLES:
        raise IdentificationError(f"{src}: too short: only {n_train} samples remain to fit after "
                                  f"holding out {holdout:.0%}; need at least {MIN_SAMPLES}")
    return IdentData(t=t - t[0], dt=dt, tilt=tilt_of(log.theta, log.phi),
                     temps=np.array(log.temperatures, dtype=float), u=np.array(log.u, float),
                     n_train=n_train, source=src)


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
