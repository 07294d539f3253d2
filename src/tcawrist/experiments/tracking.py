"""Closed-loop experiments: tracking matrix (Section V-D), workspace and bandwidth (V-C).

Every run: the controller's model is the nominal parameter set; the plant is its twin
(:func:`~tcawrist.experiments.common.twin_of`) with the load and airflow of the case. The
controller is told about the payload (the paper's operators knew what they mounted) but not
about the airflow (the paper's robustness test). 150 g means two TCAs per side, as in the
paper.

**Lead-in.** Every run starts at rest at the plant's static equilibrium and first holds the
reference's initial pose for ``LEAD_IN_S`` = 30 s (about 1.7 thermal time constants of
`calibrated`); the trajectory then starts and the metrics cover the trajectory only. This is
how a rig is operated (position, then run) and it is symmetric: each controller reaches the
start pose with its own estimator. Starting the plant on the pose instead would hand the
plant's temperatures to the PID (which needs none) but not to the NMPC's estimator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from tcawrist.control.loop import ClosedLoopResult
from tcawrist.experiments.scenario import ControllerKind, LeadIn, Scenario
from tcawrist.params import WristParams

__all__ = ["Case", "LeadIn", "TRACK_SIZES", "SizeFamily", "track_options", "run_case",
           "matrix_cases", "bandwidth_search", "bandwidth_trials_bound", "OnTrial",
           "workspace_runs", "LOADS_G", "CASE_CONTROLLERS"]


class SizeFamily:
    """Families of reference sizes (the paper gives none): chosen explicitly by a caller."""

    PAPER = "paper"
    CALIBRATED = "calibrated"


#: Top-view sizes (deg) of the tracking references per size family: the paper gives none.
#: `paper`: what its parameters can follow at these periods (docs/control.md); `calibrated`:
#: a third to a half of its 52° reach, inside its frequency limits at 60/90 s.
TRACK_SIZES: dict[str, dict[str, dict[str, float]]] = {
    SizeFamily.PAPER: {"circle": {"radius_deg": 3.0}, "square": {"side_deg": 5.0},
                       "star": {"outer_deg": 4.0, "inner_deg": 1.6}},
    SizeFamily.CALIBRATED: {"circle": {"radius_deg": 20.0}, "square": {"side_deg": 30.0},
                            "star": {"outer_deg": 25.0, "inner_deg": 10.0}},
}
PERIODS_S = {"circle": 60.0, "square": 60.0, "star": 90.0}
LEAD_IN_S = 30.0
#: The reproduction's controller labels and what runs under each.
CASE_CONTROLLERS: dict[str, ControllerKind] = {
    "nmpc": ControllerKind.NMPC_PAPER, "pid": ControllerKind.PID_PAPER,
    "nmpc-ekf": ControllerKind.NMPC_EKF}


LOADS_G = (0.0, 50.0, 150.0)
AIRFLOW_WIND_FACTOR = 1.5


@dataclass(frozen=True)
class Case:
    """One closed-loop tracking run of the reproduction's matrix."""

    controller: str
    trajectory: str
    load_g: float = 0.0
    airflow: bool = False
    period_s: float | None = None

    @property
    def key(self) -> str:
        """Short unique name."""
        air = "air" if self.airflow else "still"
        return f"{self.controller}-{self.trajectory}-{self.load_g:g}g-{air}"


def track_options(family: str, name: str, period_s: float | None = None
                  ) -> tuple[tuple[str, float], ...]:
    """Reference options of the tracking reference ``name`` in a size family."""
    sizes = TRACK_SIZES[family][name]
    period = PERIODS_S[name] if period_s is None else period_s
    return tuple(sizes.items()) + (("period_s", float(period)),)


def case_scenario(p: WristParams, case: Case, family: str, cycles: float = 1.0,
                  seed: int = 0) -> Scenario:
    """The scenario of one matrix case on preset ``p``."""
    return Scenario(model=p, controller=CASE_CONTROLLERS[case.controller],
                    trajectory=case.trajectory,
                    trajectory_options=track_options(family, case.trajectory, case.period_s),
                    load_kg=case.load_g * 1e-3,
                    wind_factor=AIRFLOW_WIND_FACTOR if case.airflow else 1.0,
                    lead_in_s=LEAD_IN_S, cycles=cycles, seed=seed)


def run_case(p: WristParams, case: Case, family: str, cycles: float = 1.0,
             seed: int = 0) -> ClosedLoopResult:
    """Run one case on preset ``p``; metrics exclude the lead-in (``meta["metrics_from_s"]``)."""
    return case_scenario(p, case, family, cycles, seed).run().result


def matrix_cases(controllers: Iterable[str] = ("nmpc", "pid"),
                 loads_g: Iterable[float] = LOADS_G) -> list[Case]:
    """circle/square/star x loads x {still air, airflow} x controllers."""
    return [Case(c, t, load, air) for air in (False, True) for load in loads_g
            for t in ("circle", "square", "star") for c in controllers]


#: ``on_trial(trial, result)``: called after each trial of :func:`bandwidth_search` with
#: ``(f, max_error_deg, ok, fallbacks, guard_clips)`` and the run's ``ClosedLoopResult``.
OnTrial = Callable[[tuple[float, float, bool, int, int], ClosedLoopResult], None]


def bandwidth_trials_bound(f_lo: float = 0.005, f_hi: float = 0.2,
                           rel_tol: float = 0.05) -> int:
    """Most trials :func:`bandwidth_search` runs for a bracket (the first at ``f_lo``, then
    one per halving of the log-bracket until ``f_hi / f_lo <= 1 + rel_tol``)."""
    ratio = math.log(f_hi / f_lo) / math.log1p(rel_tol)
    return 1 + max(0, math.ceil(math.log2(ratio) - 1e-12)) if ratio > 1 else 1


def bandwidth_search(p: WristParams, controller: str | ControllerKind = "nmpc",
                     theta_deg: float = 15.0, tolerance_frac: float = 0.2,
                     f_lo: float = 0.005, f_hi: float = 0.2, rel_tol: float = 0.05,
                     cycles: float = 2.0, plant: WristParams | None = None,
                     on_trial: OnTrial | None = None) -> tuple[float, list]:
    """Highest frequency of the circle ``theta``, ``phi = 2 pi f t`` the closed loop tracks.

    "Tracks" = the largest top-view error over the second cycle is at most
    ``tolerance_frac * theta`` (20 % of 15° = 3°), the criterion of
    :func:`tcawrist.analysis.audit.circle_frequency_limit_within`, so that the two compare
    (a controller cannot beat that physical limit). Each run holds the circle's first pose
    for the lead-in. Bisection in log-frequency; returns the frequency and the trials
    ``[(f, max_error_deg, ok, fallbacks, guard_clips), ...]`` (the last two: the loop's
    controller fallbacks and thermal-guard clips of that run).

    ``controller`` is a reproduction label (:data:`CASE_CONTROLLERS`: ``nmpc`` is the
    paper's NMPC there) or a :class:`ControllerKind`; ``plant`` the plant's parameter set
    (``None``: the twin of ``p``, as everywhere in the reproduction). At most
    :func:`bandwidth_trials_bound` trials run.
    """
    kind = controller if isinstance(controller, ControllerKind) else CASE_CONTROLLERS[controller]
    trials = []

    def ok(f: float) -> bool:
        sc = Scenario(model=p, plant=plant, controller=kind, trajectory="bandwidth",
                      trajectory_options=(("theta_deg", theta_deg), ("frequency_hz", f),
                                          ("cycles", cycles)), lead_in_s=LEAD_IN_S)
        res = sc.run().result
        m = res.metrics_from(LEAD_IN_S + (cycles - 1) / f)
        err = math.degrees(m.topview_me)
        good = err <= tolerance_frac * theta_deg
        trials.append((f, err, good, int(res.fallbacks), int(res.guard_clips)))
        if on_trial is not None:
            on_trial(trials[-1], res)
        return good

    if not ok(f_lo):
        return 0.0, trials
    lo, hi = f_lo, f_hi
    while hi / lo > 1 + rel_tol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo, trials


def workspace_runs(p: WristParams, controller: str = "nmpc") -> dict[str, ClosedLoopResult]:
    """Figs. "workspace"/"workspace2": theta steps 0-50° at phi = 90°, then the phi sweep."""
    out = {}
    for name in ("steps", "sweep"):
        hold = 0.0 if name == "steps" else LEAD_IN_S  # the sweep starts at 50°: go there first
        sc = Scenario(model=p, controller=CASE_CONTROLLERS[controller], trajectory=name,
                      lead_in_s=hold)
        out[name] = sc.run().result
    return out
