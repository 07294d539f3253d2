"""Plausibility of parameter sets: free stroke, thermal force, temperature rise needed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.analysis.audit import reach, reach_boundary
from tcawrist.analysis.plausibility import (
    FREE_STROKE_LIMIT,
    LOADED_STROKE_LIMIT,
    PUBLISHED_STROKES,
    Plausibility,
    format_table,
    plausibility,
    rise_for_pose,
    with_free_stroke,
)
from tcawrist.model import WristModel


@pytest.fixture(scope="module")
def reports() -> dict[str, Plausibility]:
    return {n: plausibility(params.load(n)) for n in ("paper", "calibrated", "plausible")}


def test_calibrated_free_stroke_by_hand(reports: dict[str, Plausibility]) -> None:
    r = reports["calibrated"]
    # c = 137.119 mN/K, k = 238 N/m, dT = 150 - 25 = 125 K, L0 = 100 mm, h = 150 mm
    assert r.rise_K == pytest.approx(125.0)
    assert 1e3 * r.c_over_k_m_per_K == pytest.approx(0.5761, abs=1e-4)  # mm/K
    assert 1e3 * r.free_stroke_m == pytest.approx(72.02, abs=0.01)  # 0.137119 * 125 / 238
    assert r.free_stroke_frac == pytest.approx(0.7202, abs=1e-4)
    assert r.loaded_stroke_frac == pytest.approx(0.4801, abs=1e-4)  # 72.0 / 150
    assert r.thermal_force_N == pytest.approx(17.14, abs=0.01)  # 0.137119 * 125
    assert r.pretension_N == pytest.approx(11.9)  # 238 * 0.050
    assert not r.within_published  # 72 % free stroke > 48 %


def test_paper_needs_620_and_715_kelvin_for_50_degrees(reports: dict[str, Plausibility]) -> None:
    r = reports["paper"]
    assert 1e3 * r.free_stroke_m == pytest.approx(12.13, abs=0.01)
    assert r.thermal_force_N == pytest.approx(2.886, abs=1e-3)
    assert r.rise_for_range_best_K == pytest.approx(618, abs=2)
    assert r.rise_for_range_weakest_K == pytest.approx(715, abs=2)
    # the weakest direction is an edge of the hexagon of heat forces: cos 30° of a vertex
    ratio = r.rise_for_range_best_K / r.rise_for_range_weakest_K
    assert ratio == pytest.approx(math.cos(math.radians(30)), rel=0.01)
    assert r.within_published


def test_only_c_over_k_is_identified(reports: dict[str, Plausibility]) -> None:
    """calibrated's c is 5.9 x the printed one, and so is c/k (k is printed in both)."""
    pa, ca = reports["paper"], reports["calibrated"]
    assert ca.c_over_k_m_per_K / pa.c_over_k_m_per_K == pytest.approx(5.94, abs=0.01)
    # the stroke needed for 50° does not depend on c: 60 % best, 69 % weakest direction
    for r in (pa, ca):
        assert r.free_stroke_for_range_best_frac == pytest.approx(0.599, abs=0.002)
        assert r.free_stroke_for_range_weakest_frac == pytest.approx(0.694, abs=0.002)
    assert ca.rise_for_range_weakest_K == pytest.approx(120.4, abs=0.5)  # < 125 K: reachable


def test_stiffer_but_stronger_reaches_no_further() -> None:
    p = params.load("plausible")
    t = p.tca
    p2 = p.replace(tca={"thermal_force_N_per_K": 2 * t.thermal_force_N_per_K,
                        "stiffness_N_per_m": 2 * t.stiffness_N_per_m})
    r1, r2 = reach(WristModel(p), n_phi=7), reach(WristModel(p2), n_phi=7)
    # same c/k: same reach up to gravity, whose share falls as k grows (slightly less reach)
    assert r2.max_theta_rad == pytest.approx(r1.max_theta_rad, rel=0.04)
    assert r2.max_theta_rad < r1.max_theta_rad


def test_linear_estimate_and_lp_agree(reports: dict[str, Plausibility]) -> None:
    for r in reports.values():
        # gravity (plate above the springs) adds a few per cent of reach
        assert r.reach_best_rad > r.linear_reach_rad
        assert r.reach_best_rad == pytest.approx(r.linear_reach_rad, rel=0.08)


def test_rise_for_pose_is_the_audit_limit_at_the_reach_boundary() -> None:
    p = params.load("paper")
    m = WristModel(p)
    b = reach_boundary(m, np.array([math.pi / 2]), tol_deg=0.001)[0]
    assert rise_for_pose(p, b, math.pi / 2, m) == pytest.approx(125.0, rel=2e-3)


def test_plausible_preset_within_published_strokes(reports: dict[str, Plausibility]) -> None:
    r = reports["plausible"]
    assert r.free_stroke_frac == pytest.approx(FREE_STROKE_LIMIT)
    assert r.loaded_stroke_frac == pytest.approx(0.32)
    assert r.within_published
    assert math.degrees(r.reach_every_rad) == pytest.approx(33.9, abs=0.2)  # not the 50°
    assert math.degrees(r.reach_best_rad) == pytest.approx(39.5, abs=0.2)


def test_with_free_stroke_recovers_calibrated_c() -> None:
    p = with_free_stroke(params.load("paper"), 0.7201626626)
    assert p.tca.thermal_force_N_per_K == pytest.approx(
        params.load("calibrated").tca.thermal_force_N_per_K, rel=1e-6)


def test_published_strokes_have_sources() -> None:
    assert FREE_STROKE_LIMIT == pytest.approx(0.48)
    assert LOADED_STROKE_LIMIT == pytest.approx(0.526)
    assert any(s.fraction == 0.49 and "Science 343" in s.source for s in PUBLISHED_STROKES)
    assert all(s.source and s.what and s.reference in ("free", "loaded")
               for s in PUBLISHED_STROKES)


def test_format_table(reports: dict[str, Plausibility]) -> None:
    rs = [reports["paper"], reports["calibrated"]]
    text = format_table(rs)
    row = next(line for line in text.splitlines() if line.startswith("dT needed for 50°"))
    assert row.endswith("618 / 715 K    104 / 120 K")
    md = format_table(rs, markdown=True).splitlines()
    assert md[0] == "| quantity | paper | calibrated |"
    stroke = next(line for line in md if line.startswith("| ... of the rest length"))
    assert stroke.endswith("| 12.1 % | 72.0 % |")
    assert format_table([]) == ""


def test_plausible_preset_matches_its_fit_record() -> None:
    """The committed preset is the one its fit recorded, and it meets the fitted limit."""
    import json
    from importlib import resources

    from tcawrist.analysis.audit import circle_frequency_limit

    fit = json.loads((resources.files("tcawrist") / "presets" / "plausible_fit.json")
                     .read_text())
    p = params.load("plausible")
    assert p.tca.thermal_mass_J_per_K == pytest.approx(fit["fitted"]["thermal_mass_J_per_K"])
    assert 1e3 * p.tca.thermal_force_N_per_K == pytest.approx(
        fit["set"]["thermal_force_mN_per_K"])
    assert p.thermal_time_constant_s == pytest.approx(10.33, abs=0.01)
    f15 = circle_frequency_limit(WristModel(p), math.radians(15.0), rel_tol=0.01)
    assert f15 == pytest.approx(0.05, rel=0.02)
    claims = fit["claims"]
    assert not claims["range_50deg_every_direction"]["reproduced"]
    assert not claims["workspace_steps_to_50deg_at_phi90"]["reproduced"]
    assert claims["circle15_within_3deg_at_0.04Hz"]["reproduced"]
    assert claims["tracking_circle20_at_60s"]["reproduced"]
