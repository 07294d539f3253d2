"""Shared pieces of the experiments: the twin of a preset and the fitted EXP sine peak."""

from __future__ import annotations

import json
from importlib import resources

from tcawrist.experiments.scenario import twin_of

__all__ = ["twin_of", "EXP_SINE_PEAK_W", "fitted_sine_peak"]

#: Peak power (W) of the EXP#1-#4 sines of a preset without a fit record.
EXP_SINE_PEAK_W = 3.0


def fitted_sine_peak(record: str = "calibrated_fit.json") -> float:
    """The EXP#1-#4 sine peak (W) of a preset's fit record in ``tcawrist/presets``.

    The `calibrated` preset's record (scripts/fit_calibrated.py) holds the peak fitted to
    the paper's EXP amplitudes; callers that reproduce EXP#1-#4 on that preset pass it
    explicitly (nothing is switched on a parameter set's name).
    """
    fit = json.loads((resources.files("tcawrist") / "presets" / record).read_text())
    return float(fit["fitted"]["exp_sine_peak_W"])
