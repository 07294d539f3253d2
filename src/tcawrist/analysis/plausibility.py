"""Physical plausibility of a parameter set: what its TCAs would have to do.

The audit (:mod:`tcawrist.analysis.audit`) asks what a parameter set can do; this module
asks what it *implies* about the actuator, so that it can be held against published TCAs.

The wrist's statics depend on the TCA through one combination only. In tilt coordinates the
three springs give a restoring force ``6 r^2 k t`` (the pretension ``k (h - L0)`` cancels,
since the attachment directions sum to zero) and the heat force of one TCA is
``2 r c dT``; without gravity the reach towards a TCA is therefore

    ``sin(theta / 2) = c dT / (3 r k)``,

so the static reach identifies ``c / k`` and not ``c`` (nor ``k``) alone. The frequency limit
adds the thermal time constant ``C_th / lambda``. A stronger-but-stiffer TCA at the same
``c / k`` reaches the same poses.

``c dT / k`` is the contraction of one TCA at constant tension when it is heated by
``dT = T_max - T_amb``, the *stroke* of the linear model ``F = k (L - L0) + c dT``. It is
reported relative to two lengths, because the literature uses both:

* the rest length ``L0`` (the *free stroke*, contraction without load);
* the loaded length in the wrist, ``h``: at the neutral pose every TCA is stretched from
  ``L0`` to the plate distance ``h`` by the pretension ``k (h - L0)``, and heating at that
  tension shortens it by ``c dT / k`` (the loaded stroke of an isotonic test).

The ranges the strokes are compared with are in :data:`PUBLISHED_STROKES`, each with its
source.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linprog

from tcawrist.analysis.audit import heat_force_matrix, reach, required_heat_force
from tcawrist.model.wrist import WristModel
from tcawrist.params import WristParams

__all__ = [
    "PublishedStroke",
    "PUBLISHED_STROKES",
    "FREE_STROKE_LIMIT",
    "LOADED_STROKE_LIMIT",
    "Plausibility",
    "plausibility",
    "rise_for_pose",
    "rise_for_range",
    "with_free_stroke",
    "format_table",
]


@dataclass(frozen=True)
class PublishedStroke:
    """One published TCA stroke (a fraction), with its source."""

    fraction: float  #: contraction / reference length
    reference: str  #: "free" (no load, of the unloaded length) or "loaded" (under a load)
    what: str
    source: str


#: Published strokes of coiled polymer (TCA) muscles. Only figures stated in the sources'
#: abstracts are listed.
PUBLISHED_STROKES: tuple[PublishedStroke, ...] = (
    PublishedStroke(0.30, "loaded",
                    "thermally driven muscles from ordinary fibres: 'more than 30 %'",
                    "Haines et al., 'New twist on artificial muscles', PNAS 113 (2016)"),
    PublishedStroke(0.49, "loaded",
                    "largest contraction of the first coiled fishing-line/thread muscles",
                    "Haines et al., 'Artificial muscles from fishing line and sewing thread', "
                    "Science 343, 868-872 (2014), doi:10.1126/science.1246906"),
    PublishedStroke(0.48, "free",
                    "free stroke (no preload) with a purpose-made fabrication; conventional "
                    "TCAs need a preload for a large contraction",
                    "'Twisted-and-coiled actuators with free strokes enable soft robots with "
                    "programmable motions', Soft Robotics, doi:10.1089/soro.2019.0175"),
    PublishedStroke(0.526, "loaded",
                    "largest stroke, with an optimised fabrication load",
                    "Wu & Zheng, 'A modeling of twisted and coiled polymer artificial muscles "
                    "based on elastic rod theory', Actuators (MDPI) 2020"),
)
#: Largest published free stroke (fraction of the unloaded length).
FREE_STROKE_LIMIT = max(s.fraction for s in PUBLISHED_STROKES if s.reference == "free")
#: Largest published loaded stroke (fraction of the loaded length).
LOADED_STROKE_LIMIT = max(s.fraction for s in PUBLISHED_STROKES if s.reference == "loaded")


def _rise(params: WristParams) -> float:
    """Admissible temperature rise (K): ``min(T_max - T_amb, P_max / lambda)``, as the audit."""
    lam = min(params.effective_tca()["lam"])
    return min(params.supply.max_temperature_C - params.environment.ambient_C,
               params.max_power_W / lam)


def rise_for_pose(params: WristParams, theta: float, phi: float,
                  model: WristModel | None = None) -> float:
    """Least common temperature limit (K) that lets the wrist hold the pose ``(theta, phi)``.

    Linear programme: minimise ``t`` over the temperature rises with ``B dT = Q_req`` and
    ``0 <= dT_i <= t``, where ``Q_req`` is the static heat force of the pose (inverse
    dynamics, :func:`tcawrist.analysis.audit.required_heat_force`) and ``B`` the heat-force
    matrix. Power is not limited here: the answer is the temperature rise the parameters
    *would need*, however it were supplied.

    Parameters
    ----------
    params
        The parameter set.
    theta, phi
        Bending angle and direction (rad).
    model
        The derived model of ``params`` (built when omitted).

    Returns
    -------
    float
        ``t`` in K (``inf`` if no temperatures produce the pose).
    """
    model = WristModel(params) if model is None else model
    B = heat_force_matrix(params)
    tilt = math.sin(theta / 2) * np.array([[math.cos(phi), math.sin(phi)]])
    q = required_heat_force(model, tilt)[0]
    res = linprog(np.array([0.0, 0.0, 0.0, 1.0]),
                  A_ub=np.hstack([np.eye(3), -np.ones((3, 1))]), b_ub=np.zeros(3),
                  A_eq=np.hstack([B, np.zeros((2, 1))]), b_eq=q,
                  bounds=[(0.0, None)] * 4, method="highs")
    return float(res.x[-1]) if res.status == 0 else math.inf


def rise_for_range(params: WristParams, theta: float, n_phi: int = 25,
                   model: WristModel | None = None) -> tuple[float, float]:
    """Temperature rise (K) needed to hold ``theta`` in the best and in the weakest direction.

    Directions are sampled over one 120° sector (the mechanism's symmetry covers the rest);
    with the default 5° grid both extremes (towards a TCA or between two, and halfway) are
    on the grid.

    Returns
    -------
    tuple of float
        ``(best, weakest)``: the least and the largest over the directions.
    """
    model = WristModel(params) if model is None else model
    phi = math.pi / 2 + np.linspace(0.0, 2 * math.pi / 3, n_phi)
    need = np.array([rise_for_pose(params, theta, ph, model) for ph in phi])
    return float(need.min()), float(need.max())


def with_free_stroke(params: WristParams, fraction: float) -> WristParams:
    """The parameter set with ``c`` scaled so that the free stroke ``c dT / (k L0)`` is
    ``fraction`` (``k``, the geometry and everything else unchanged)."""
    t = params.tca
    c = fraction * t.rest_length_m * t.stiffness_N_per_m / _rise(params)
    return params.replace(tca={"thermal_force_N_per_K": c})


@dataclass(frozen=True)
class Plausibility:
    """What a parameter set implies about its TCAs (SI units; see :func:`plausibility`).

    ``*_frac`` values are fractions (0.72 is 72 %). Per-TCA values are nominal (twin
    scale factors are not applied); ``count_per_side`` cancels in ``c / k``.
    """

    params: str
    rise_K: float  #: dT = min(T_max - T_amb, P_max / lambda)
    thermal_force_N_per_K: float  #: c, one TCA
    stiffness_N_per_m: float  #: k, one TCA
    c_over_k_m_per_K: float  #: the combination the reach and bandwidth identify
    rest_length_m: float  #: L0
    loaded_length_m: float  #: h, the TCA length at the neutral pose
    pretension_N: float  #: k (h - L0), one TCA at the neutral pose
    thermal_force_N: float  #: c dT, blocked force at the temperature limit
    free_stroke_m: float  #: c dT / k
    free_stroke_frac: float  #: of L0
    loaded_stroke_frac: float  #: of h
    within_published: bool  #: free <= FREE_STROKE_LIMIT and loaded <= LOADED_STROKE_LIMIT
    linear_reach_rad: float  #: 2 asin(c dT / (3 r k)), best direction, no gravity
    reach_best_rad: float  #: audit LP, best direction
    reach_every_rad: float  #: audit LP, every direction
    range_rad: float  #: the range the next four refer to (the paper's 50°)
    rise_for_range_best_K: float  #: dT the parameters need to hold ``range`` (best dir.)
    rise_for_range_weakest_K: float  #: ... in the weakest direction
    free_stroke_for_range_best_frac: float  #: c dT_needed / (k L0), best direction
    free_stroke_for_range_weakest_frac: float  #: ... weakest direction

    def as_dict(self) -> dict:
        """Plain dict (JSON-ready)."""
        return asdict(self)


def plausibility(params: WristParams, range_deg: float = 50.0, n_phi: int = 13,
                 ) -> Plausibility:
    """The free stroke, thermal force and temperature rise a parameter set implies.

    Parameters
    ----------
    params
        The parameter set.
    range_deg
        Bending angle (deg) for which the needed temperature rise is computed; the paper's
        50° range by default.
    n_phi
        Directions over one 120° sector for the audit's reach (13: a 10° grid).

    Returns
    -------
    Plausibility
    """
    model = WristModel(params)
    t, g = params.tca, params.geometry
    dT = _rise(params)
    c, k, L0, h = t.thermal_force_N_per_K, t.stiffness_N_per_m, t.rest_length_m, \
        g.plate_distance_m
    stroke = c * dT / k
    r = reach(model, n_phi=n_phi)
    best, weakest = rise_for_range(params, math.radians(range_deg), model=model)
    return Plausibility(
        params=params.name,
        rise_K=dT,
        thermal_force_N_per_K=c,
        stiffness_N_per_m=k,
        c_over_k_m_per_K=c / k,
        rest_length_m=L0,
        loaded_length_m=h,
        pretension_N=k * (h - L0),
        thermal_force_N=c * dT,
        free_stroke_m=stroke,
        free_stroke_frac=stroke / L0,
        loaded_stroke_frac=stroke / h,
        within_published=stroke / L0 <= FREE_STROKE_LIMIT and stroke / h <= LOADED_STROKE_LIMIT,
        linear_reach_rad=2 * math.asin(min(1.0, stroke / (3 * g.plate_radius_m))),
        reach_best_rad=r.max_theta_rad,
        reach_every_rad=r.full_circle_theta_rad,
        range_rad=math.radians(range_deg),
        rise_for_range_best_K=best,
        rise_for_range_weakest_K=weakest,
        free_stroke_for_range_best_frac=c * best / (k * L0),
        free_stroke_for_range_weakest_frac=c * weakest / (k * L0),
    )


def _rows(p: Plausibility) -> list[tuple[str, str]]:
    rng = math.degrees(p.range_rad)
    return [
        ("temperature rise dT (T_max - T_amb)", f"{p.rise_K:.0f} K"),
        ("c (one TCA)", f"{1e3 * p.thermal_force_N_per_K:.2f} mN/K"),
        ("k (one TCA)", f"{p.stiffness_N_per_m:.0f} N/m"),
        ("c/k (what reach identifies)", f"{1e3 * p.c_over_k_m_per_K:.3f} mm/K"),
        ("rest length L0 / loaded length h",
         f"{1e3 * p.rest_length_m:.0f} / {1e3 * p.loaded_length_m:.0f} mm"),
        ("pretension k (h - L0) at rest", f"{p.pretension_N:.1f} N"),
        ("thermal force c dT", f"{p.thermal_force_N:.1f} N"),
        ("free stroke c dT/k", f"{1e3 * p.free_stroke_m:.1f} mm"),
        ("... of the rest length L0 (free stroke)", f"{100 * p.free_stroke_frac:.1f} %"),
        ("... of the loaded length h (loaded stroke)", f"{100 * p.loaded_stroke_frac:.1f} %"),
        (f"within published strokes (free <= {100 * FREE_STROKE_LIMIT:.0f} %, "
         f"loaded <= {100 * LOADED_STROKE_LIMIT:.1f} %)",
         "yes" if p.within_published else "no"),
        ("reach, best direction (LP; linear estimate)",
         f"{math.degrees(p.reach_best_rad):.1f}° ({math.degrees(p.linear_reach_rad):.1f}°)"),
        ("reach, every direction (LP)", f"{math.degrees(p.reach_every_rad):.1f}°"),
        (f"dT needed for {rng:g}°, best / weakest direction",
         f"{p.rise_for_range_best_K:.0f} / {p.rise_for_range_weakest_K:.0f} K"),
        (f"free stroke needed for {rng:g}°, best / weakest",
         f"{100 * p.free_stroke_for_range_best_frac:.0f} / "
         f"{100 * p.free_stroke_for_range_weakest_frac:.0f} %"),
    ]


def format_table(reports: list[Plausibility], markdown: bool = False) -> str:
    """One column per parameter set, one row per quantity (mm, °, % at this edge only).

    Parameters
    ----------
    reports
        Results of :func:`plausibility`, in column order.
    markdown
        A Markdown table instead of aligned plain text.

    Returns
    -------
    str
        The table, ending with a newline.
    """
    if not reports:
        return ""
    cols = [_rows(p) for p in reports]
    labels = [q for q, _ in cols[0]]
    head = ["quantity", *(p.params for p in reports)]
    body = [[lab, *(c[i][1] for c in cols)] for i, lab in enumerate(labels)]
    if markdown:
        lines = ["| " + " | ".join(head) + " |",
                 "|" + "|".join(["---"] + ["--:"] * len(reports)) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in body]
        return "\n".join(lines) + "\n"
    widths = [max(len(r[j]) for r in [head, *body]) for j in range(len(head))]
    fmt = [r[0].ljust(widths[0]) + "  " + "  ".join(
        v.rjust(w) for v, w in zip(r[1:], widths[1:], strict=True)) for r in [head, *body]]
    fmt.insert(1, "-" * len(fmt[0]))
    return "\n".join(line.rstrip() for line in fmt) + "\n"
