"""Where each reproduced number comes from: predicted, fitted or tuned.

The reproduction runs on stand-in parameter sets (docs/reproduction.md), so an agreement with
the paper can mean three different things:

* :attr:`Provenance.PREDICTED`: out of sample. Nothing was fitted or chosen to make this
  number match the paper (the printed parameters read literally count as predicted, and so
  do closed-loop outcomes on a fitted plant that were not fit targets).
* :attr:`Provenance.FITTED`: a fit target of a preset (`scripts/fit_calibrated.py`,
  `scripts/fit_plausible.py`), or a number that follows from a fitted value without further
  modelling (the mini's reach follows from `calibrated`'s fitted c/k through chosen scalings).
* :attr:`Provenance.TUNED`: a modelling choice made so that the number matches: the twin's
  effects (tuned on EXP#1-#4's errors), the mini's scalings (chosen from the paper's size and
  mass) or the `plausible` preset's stroke cap (set to the literature's largest).

:data:`QUANTITIES` maps the paths of ``results.json`` (keys joined by ``/``, list indices as
numbers; ``fnmatch`` patterns, first match wins) and a few report rows that are not in it
(``report/...``) to a :class:`Tag` with a one-line reason. :data:`SETTINGS` lists the paths
that are inputs or run facts rather than results. :func:`provenance_of` resolves one path,
:func:`tag_results` a whole results mapping, and :data:`SECTIONS` summarises each section
of the report.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

__all__ = [
    "Provenance",
    "Tag",
    "QUANTITIES",
    "SETTINGS",
    "SECTIONS",
    "FIT_TARGET_PATHS",
    "provenance_of",
    "flatten",
    "tag_results",
]


class Provenance(StrEnum):
    """How a reproduced number relates to the paper (see the module docstring)."""

    PREDICTED = "predicted"
    FITTED = "fitted"
    TUNED = "tuned"


@dataclass(frozen=True)
class Tag:
    """A provenance with its one-line reason."""

    provenance: Provenance
    reason: str


P, F, T = Provenance.PREDICTED, Provenance.FITTED, Provenance.TUNED

#: results.json paths (fnmatch patterns, first match wins) that are not results
SETTINGS: tuple[str, ...] = (
    "wall_time_s", "quick", "jobs", "seed", "task_wall_s", "task_wall_s/*",
    "audit_*/params", "audit_*/max_power_W", "audit_*/max_temperature_C",
    "audit_*/max_rise_K", "audit_*/circle_theta_deg", "audit_*/circle_tolerance_deg",
    "*/n_samples", "*/n_phi_samples", "validation/rows/*/name", "tracking/*/u_max",
    # the layout, inputs and the loop's counters (run facts, not results)
    "format", "presets/*", "provenance", "provenance/*", "tracking/*/key/*",
    "bandwidth_runs/*", "validation/sine_peak_W", "plausibility/*/params",
    "plausibility/*/range_rad", "plausibility/*/plate_radius_m", "*/fallbacks",
    "*/guard_clips", "*/events", "*/not_ok_steps",
    # the robustness and arm sections: their settings and labels
    "robustness/samples_per_condition", "robustness/failed", "robustness/worst/*/case_id",
    "robustness/worst/*/study", "arm/quick", "arm/model", "arm/rows/*/plant",
    "arm/rows/*/trajectory", "arm/rows/*/controller", "arm/rows/*/solve_*",
    "arm/sweep/samples", "arm/sweep/seed", "arm/sweep/spread", "arm/sweep/payload_kg*",
    "arm/sweep/trajectory", "arm/sweep/period_s", "arm/sweep/lead_in_s",
    "arm/sweep/guard_model_error", "arm/sweep/rows/*/sample", "arm/sweep/rows/*/controller",
    "arm/sweep/rows/*/errors*", "arm/sweep/rows/*/extra_payload_kg",
)

#: provenance of each reproduced quantity (fnmatch patterns over results.json paths and
#: ``report/...`` rows, first match wins)
QUANTITIES: tuple[tuple[str, Tag], ...] = (
    # ---------------------------------------------------------------- beyond the paper
    ("robustness/*", Tag(P, "controllers on plants with k, c, lambda, C_th drawn in "
                            "x[0.7, 1.3]: nothing fitted or tuned to these plants")),
    ("arm/*", Tag(P, "the arm's controllers on its twin and perturbed twins; nothing "
                     "fitted to the paper's arm")),
    # ---------------------------------------------------------------- audits
    ("audit_[cp]*/hold_power_at_reach_W", Tag(P, "two TCAs held at T_max: 2 lambda dT with "
                                                 "the printed lambda; no fitted value enters")),
    ("audit_mini/hold_power_at_reach_W", Tag(P, "2 lambda dT with lambda scaled as the TCA "
                                                "length (a chosen scaling); nothing fitted")),
    ("audit_paper/*", Tag(P, "Table 'para' read literally; nothing fitted")),
    ("audit_calibrated/reach_full_circle_deg", Tag(F, "fit target of calibrated (52°)")),
    ("audit_calibrated/reach_max_deg", Tag(F, "follows from the fitted c/k, as the "
                                              "every-direction reach does")),
    ("audit_calibrated/circle_frequency_limit_Hz",
     Tag(F, "fit target of calibrated (0.05 Hz exact tracking of the 15° circle)")),
    ("audit_calibrated/circle_frequency_limit_within_Hz",
     Tag(F, "follows from the fitted c/k and C_th")),
    ("audit_calibrated/thermal_time_constant_s", Tag(F, "C_th fitted, lambda printed")),
    ("audit_calibrated/claims*", Tag(F, "the fit targets were chosen so that both claims "
                                        "hold; 'possible' is by construction")),
    ("audit_mini/*", Tag(F, "calibrated's fitted c/k and C_th/lambda carried over by chosen "
                            "scalings; not an independent prediction")),
    ("audit_plausible/reach_*", Tag(P, "follows from the stroke cap (the literature's) and the "
                                       "printed geometry; no paper number used")),
    ("audit_plausible/circle_frequency_limit_Hz",
     Tag(F, "fit target of plausible (0.05 Hz exact tracking of the 15° circle)")),
    ("audit_plausible/claims/range*", Tag(P, "reach follows from the stroke cap; the paper's "
                                             "50° was not a target")),
    ("audit_plausible/*", Tag(F, "follows from plausible's fitted C_th and set c")),
    # ---------------------------------------------------------------- model validation
    ("validation/rows/*/theta_amplitude_period",
     Tag(F, "largest theta of one period; the EXP#1-#4 amplitudes are fit targets")),
    ("validation/rows/*/theta_amplitude",
     Tag(F, "EXP#1-#4 amplitudes are fit targets (sine peak A and C_th)")),
    ("validation/rows/*/phi_amplitude",
     Tag(P, "set by the input phases and the geometry; not fitted")),
    ("validation/rows/*/theta_*", Tag(T, "the twin's effects were tuned so that EXP#1-#4's "
                                         "theta errors are of the paper's size")),
    ("validation/rows/*/phi_*", Tag(T, "a by-product of the twin effects tuned on theta (the "
                                       "phi errors were not a target)")),
    ("validation/pct/theta_*", Tag(T, "matched by tuning the twin's effects")),
    ("validation/pct/phi_*", Tag(T, "a by-product of the twin effects tuned on theta")),
    # ---------------------------------------------------------------- workspace
    ("workspace/stop/reach_*", Tag(F, "LP reach of calibrated (or its twin), whose c/k "
                                      "is fitted")),
    ("workspace/stop/static_*", Tag(F, "the twin's static pose at the run's temperatures; "
                                       "calibrated's c/k is fitted")),
    ("workspace/*", Tag(P, "closed-loop errors; their size follows from 50° being 96 % of "
                           "calibrated's fitted reach in the weakest direction")),
    ("report/workspace_feasibility", Tag(F, "50° is inside the fitted 52° reach by "
                                            "construction")),
    # ---------------------------------------------------------------- bandwidth
    ("bandwidth_calibrated_nmpc", Tag(F, "under the fitted physical limit (0.05 Hz exact, "
                                         "0.066 Hz within 3°), chosen from the paper's 0.04 Hz")),
    ("bandwidth_calibrated_pid", Tag(P, "closed-loop outcome on the fitted plant; the paper "
                                        "prints no PID bandwidth")),
    ("bandwidth_mini_nmpc", Tag(F, "under the mini's physical limit, which follows from "
                                   "calibrated's fit through chosen scalings")),
    ("bandwidth_mini_pid", Tag(P, "closed-loop outcome; the paper prints no PID bandwidth")),
    # ---------------------------------------------------------------- tracking
    ("improvement_*", Tag(P, "NMPC-over-PID improvements: not fitted or tuned (out of "
                             "sample)")),
    ("tracking/*", Tag(P, "closed-loop tracking errors and temperatures: not fitted or tuned "
                          "(out of sample)")),
    # ---------------------------------------------------------------- mini
    ("mini/improvement_*", Tag(P, "NMPC-over-PID improvements of the mini: out of sample")),
    ("mini/reach_deg", Tag(F, "calibrated's fitted c/k through the chosen length and radius "
                              "scalings")),
    ("mini/bandwidth_Hz", Tag(F, "under the mini's physical limit, from calibrated's fitted "
                                 "C_th/lambda (kept at 18 s by the scaling)")),
    ("report/mini_dimensions", Tag(T, "lengths scaled by 70/170 and radii by 45/90, chosen "
                                      "from the paper's size")),
    ("report/mini_mass", Tag(T, "masses scaled by 58.5/230, chosen from the paper's mass")),
    # ---------------------------------------------------------------- report rows
    ("report/motion_range_row", Tag(F, "calibrated's fit target (52°), a static LP bound; the "
                                       "closed loop reached about 46°")),
    ("report/robot_row_frequency", Tag(F, "the NMPC bandwidth under the fitted limit")),
    ("report/audit_claims_calibrated", Tag(F, "'possible' by construction of the fit")),
    # ---------------------------------------------------------------- plausibility
    ("plausibility/paper/*", Tag(P, "computed from Table 'para' read literally")),
    ("plausibility/calibrated/*", Tag(F, "follows from calibrated's fitted c (c/k)")),
    ("plausibility/mini/*", Tag(F, "follows from calibrated's fitted c through the mini's "
                                   "scalings")),
    ("plausibility/plausible/reach_*", Tag(P, "follows from the stroke cap and the printed "
                                              "geometry")),
    ("plausibility/plausible/circle*", Tag(F, "follows from plausible's fitted C_th")),
    ("plausibility/plausible/*", Tag(T, "c set so that the free stroke is the literature's "
                                        "largest (48 %)")),
)

#: where the fit targets of ``presets/<preset>_fit.json`` appear in results.json (targets
#: the report does not show, such as plausible's EXP amplitudes, are left out)
FIT_TARGET_PATHS: Mapping[str, Mapping[str, str]] = {
    "calibrated": {
        "reach_full_circle_deg": "audit_calibrated/reach_full_circle_deg",
        "circle15_limit_Hz": "audit_calibrated/circle_frequency_limit_Hz",
        "exp1_theta_max_deg": "validation/rows/0/theta_amplitude",
        "exp2_theta_max_deg": "validation/rows/1/theta_amplitude",
        "exp3_theta_max_deg": "validation/rows/2/theta_amplitude",
        "exp4_theta_max_deg": "validation/rows/3/theta_amplitude",
    },
    "plausible": {
        "circle15_limit_Hz": "audit_plausible/circle_frequency_limit_Hz",
    },
}


@dataclass(frozen=True)
class SectionTag:
    """Summary of one report section: the provenances it contains and a short note."""

    section: str
    provenances: tuple[Provenance, ...]
    note: str


#: the report's sections, for the table at its top
SECTIONS: tuple[SectionTag, ...] = (
    SectionTag("Parameter audit", (P, F),
               "paper: predicted from Table 'para'; calibrated and mini: fit targets or "
               "their consequences"),
    SectionTag("Model validation EXP#1-#4", (T, F),
               "errors: twin tuned to the paper's size; theta amplitudes: fit targets"),
    SectionTag("Workspace", (F, P),
               "feasibility by construction (fitted reach); the closed-loop errors are "
               "outcomes"),
    SectionTag("Bandwidth", (F, P),
               "NMPC: under the fitted physical limit; PID: closed-loop outcome"),
    SectionTag("Trajectory tracking and improvements", (P,),
               "out of sample: nothing was fitted or tuned to these"),
    SectionTag("Miniaturized wrist", (F, T, P),
               "range and bandwidth follow from calibrated's fit through chosen scalings; "
               "size and mass chosen; improvements out of sample"),
    SectionTag("Comparison against other designs", (F,),
               "motion range and frequency are calibrated's fit targets"),
    SectionTag("What the paper's numbers imply", (P, F, T),
               "paper: predicted; calibrated/mini: follow from the fit; plausible: stroke "
               "set to the literature's largest"),
    SectionTag("Robustness (beyond the paper)", (P,),
               "controllers on perturbed plants: nothing fitted or tuned to them (the tuned "
               "PID's gains come from the nominal twin)"),
    SectionTag("The multi-segment arm (beyond the paper)", (P,),
               "the arm's controllers on its twin, perturbed twins and a seeded sweep of "
               "perturbed arms; nothing fitted to the paper's arm"),
    SectionTag("Beyond the paper: active cooling", (P,),
               "fans with a gain from a forced-convection estimate (docs/fans.md); bounds "
               "and closed loops predicted; fans.json tags every number"),
)


def provenance_of(path: str) -> Tag | None:
    """The tag of a results.json path (``"audit_calibrated/reach_max_deg"``).

    Parameters
    ----------
    path
        Keys joined by ``/`` (list indices as numbers), or a ``report/...`` row.

    Returns
    -------
    Tag or None
        None for a setting or run fact (:data:`SETTINGS`).

    Raises
    ------
    KeyError
        If the path matches neither :data:`SETTINGS` nor :data:`QUANTITIES`.
    """
    if any(fnmatch.fnmatchcase(path, pat) for pat in SETTINGS):
        return None
    for pat, tag in QUANTITIES:
        if fnmatch.fnmatchcase(path, pat):
            return tag
    raise KeyError(f"{path}: no provenance recorded (add it to tcawrist.experiments."
                   "provenance.QUANTITIES or SETTINGS)")


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Leaves of a nested mapping/list as ``{path: value}`` (paths as in :func:`provenance_of`).

    A list of numbers (an improvement row) is one leaf.
    """
    out: dict[str, Any] = {}
    if isinstance(tree, Mapping):
        items = [(str(k), v) for k, v in tree.items()]
    elif isinstance(tree, list | tuple) and any(isinstance(v, Mapping | list | tuple)
                                                for v in tree):
        items = [(str(i), v) for i, v in enumerate(tree)]
    else:
        return {prefix: tree}
    for key, value in items:
        out.update(flatten(value, f"{prefix}/{key}" if prefix else key))
    return out


def tag_results(results: Mapping[str, Any]) -> dict[str, str]:
    """``{path: provenance}`` for every result leaf of a results mapping (settings left out).

    Raises
    ------
    KeyError
        If a leaf has no recorded provenance.
    """
    tags = {}
    for path in flatten(results):
        tag = provenance_of(path)
        if tag is not None:
            tags[path] = tag.provenance.value
    return tags
