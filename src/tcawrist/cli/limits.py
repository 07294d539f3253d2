"""Resource bounds of a run, checked before it starts: periods, memory, computing time.

A run of ``duration`` seconds at a period ``dt`` keeps one row per period in memory and
in its log. :func:`check_run_length` refuses, with the estimate and the fix, a run that
is empty (shorter than one period), has more than :data:`MAX_PERIODS` periods, or a
period that is not a finite number of seconds inside :data:`DT_RANGE_S`.
"""

from __future__ import annotations

import math

__all__ = ["MAX_PERIODS", "DT_RANGE_S", "RunLengthError", "check_run_length",
           "nyquist_check"]

#: Largest number of control periods in one run: 10^6 (27.8 h simulated at 0.1 s).
MAX_PERIODS = 1_000_000
#: Accepted control periods (s): 0.1 ms to 10 s.
DT_RANGE_S = (1e-4, 10.0)
#: Memory per period of a run in the loop and its log (bytes, measured order).
BYTES_PER_PERIOD = 600
#: Computing time per period by kind of run (s, order of magnitude on one core).
SECONDS_PER_PERIOD = {"open loop": 5e-5, "pid": 3e-4, "nmpc": 2e-3}


class RunLengthError(ValueError):
    """A run's duration or period is out of bounds; the message names the option and fix."""


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000:
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def _fmt_time(s: float) -> str:
    if s < 120:
        return f"{s:.3g} s"
    if s < 7200:
        return f"{s / 60:.3g} min"
    if s < 2 * 86400 * 365:
        return f"{s / 3600:.3g} h"
    return f"{s / 86400 / 365:.3g} years"


def check_run_length(duration_s: float, dt_s: float, *, kind: str = "open loop",
                     duration_option: str = "--duration", dt_option: str = "--dt") -> int:
    """The number of periods of a run, after checking its bounds.

    Parameters
    ----------
    duration_s
        Run length (s).
    dt_s
        Control (sample) period (s).
    kind
        ``"open loop"``, ``"pid"`` or ``"nmpc"``: the time estimate of the message.
    duration_option, dt_option
        Option names for the messages.

    Returns
    -------
    int
        Periods of the run.

    Raises
    ------
    RunLengthError
        ``dt`` not finite or outside :data:`DT_RANGE_S`, ``duration`` not finite, not
        positive or shorter than one period, or more than :data:`MAX_PERIODS` periods
        (the message gives the memory and time it would take).
    """
    lo, hi = DT_RANGE_S
    if not (math.isfinite(dt_s) and lo <= dt_s <= hi):
        raise RunLengthError(f"{dt_option}: the period must be a finite number of seconds in "
                             f"[{lo:g}, {hi:g}], got {dt_s:g}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise RunLengthError(f"{duration_option}: must be a finite time > 0 s, got "
                             f"{duration_s:g} s")
    per = f"{dt_option} {dt_s:g} s" if dt_option else f"the control period, {dt_s:g} s"
    if duration_s < dt_s:
        raise RunLengthError(f"{duration_option}: {duration_s:g} s is shorter than one "
                             f"period ({per}); give at least {dt_s:g} s")
    periods = duration_s / dt_s
    if periods > MAX_PERIODS:
        mem = periods * BYTES_PER_PERIOD
        cpu = periods * SECONDS_PER_PERIOD.get(kind, SECONDS_PER_PERIOD["open loop"])
        raise RunLengthError(
            f"{duration_option}: {duration_s:g} s at a period of {dt_s:g} s is {periods:.3g} "
            f"periods (about {_fmt_bytes(mem)} of memory and log, {_fmt_time(cpu)} of "
            f"computing); the limit is {MAX_PERIODS:,} periods "
            f"({MAX_PERIODS * dt_s:g} s at this period): shorten {duration_option}"
            + (f" or lengthen {dt_option}" if dt_option else ""))
    return int(math.floor(periods + 1e-9))


def nyquist_check(freq_Hz: float, dt_s: float, option: str = "--freq",
                  dt_option: str = "--dt") -> str | None:
    """Refuse a sine above the Nyquist limit of its sampling; warn when barely sampled.

    A sine of frequency ``f`` held for ``dt`` (zero-order hold at the control period) is
    seen at its alias ``|f - n / dt|``; from ``f = 1 / (2 dt)`` on it is not the input
    asked for (``f = 1/dt``: every sample equal, a constant).

    Returns
    -------
    str or None
        A warning when the sine has fewer than 10 samples per period, else None.

    Raises
    ------
    RunLengthError
        ``f >= 1 / (2 dt)``: the message names the Nyquist limit and the alias.
    """
    fs = 1.0 / dt_s
    nyq = fs / 2
    if freq_Hz >= nyq:
        alias = abs(freq_Hz - fs * round(freq_Hz / fs))
        raise RunLengthError(
            f"{option}: {freq_Hz:g} Hz is at or above the Nyquist limit {nyq:g} Hz of "
            f"{dt_option} {dt_s:g} s: sampled every {dt_s:g} s it is a sine of {alias:.3g} Hz"
            + (" (a constant: every sample the same power)" if alias < 1e-9 * fs else "")
            + f"; lower {option} below {nyq:g} Hz or shorten {dt_option} below "
              f"{1 / (2 * freq_Hz):.3g} s")
    per_period = fs / freq_Hz
    if per_period < 10:
        return (f"{option}: {freq_Hz:g} Hz is sampled only {per_period:.3g} times per period "
                f"at {dt_option} {dt_s:g} s (Nyquist limit {nyq:g} Hz): the input is a "
                f"coarse staircase; shorten {dt_option} for a smooth sine")
    return None
