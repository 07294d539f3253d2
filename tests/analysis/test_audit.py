"""Parameter audit: static reach and the physical tracking-frequency limit (by LP)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.analysis.audit import (
    audit,
    circle_frequency_limit,
    circle_is_feasible,
    reach_boundary,
)
from tcawrist.model import WristModel
from tcawrist.sim import simulate


def test_reach_of_paper_parameters(model: WristModel) -> None:
    p = model.params
    phi = np.radians([90.0, 120.0, 150.0])
    b = np.degrees(reach_boundary(model, phi))
    # towards a TCA and between two TCAs: the vertices; halfway: the edge (cos 30° smaller)
    assert b[0] == pytest.approx(9.74, abs=0.05)
    assert b[2] == pytest.approx(b[0], abs=0.05)
    assert b[1] == pytest.approx(b[0] * math.cos(math.radians(30)), rel=0.02)
    # linear estimate without gravity: sin(theta/2) = c dT / (3 r k)
    dT = p.supply.max_temperature_C - p.environment.ambient_C
    lin = 2 * math.asin(p.tca.thermal_force_N_per_K * dT / (3 * p.geometry.plate_radius_m
                                                             * p.tca.stiffness_N_per_m))
    assert b[0] == pytest.approx(math.degrees(lin), rel=0.05)


def test_static_reach_matches_simulation(model: WristModel) -> None:
    """At the reach boundary towards TCA 1, T1 = T_max holds the simulated wrist there."""
    p = model.params
    dT = p.supply.max_temperature_C - p.environment.ambient_C
    x0 = model.rest_state()
    x0[4] += dT
    res = simulate(model, lambda t: [dT * p.tca.conductance_W_per_K, 0, 0], 30.0, x0=x0)
    b = reach_boundary(model, np.array([math.pi / 2]), tol_deg=0.001)[0]
    assert math.degrees(res.theta[-1]) == pytest.approx(math.degrees(b), abs=0.005)


def test_frequency_limit_decreases_with_size(model: WristModel) -> None:
    f2 = circle_frequency_limit(model, math.radians(2.0))
    f5 = circle_frequency_limit(model, math.radians(5.0))
    assert 0 < f5 < f2
    assert circle_frequency_limit(model, math.radians(15.0)) == 0.0  # beyond static reach


def test_feasible_power_really_tracks_the_circle(model: WristModel) -> None:
    """The LP's admissible input, applied open loop to the full model, follows the circle."""
    theta = math.radians(3.0)
    f = 0.5 * circle_frequency_limit(model, theta)
    K = 200
    ok, P, dT = circle_is_feasible(model, theta, f, K=K, return_solution=True)
    assert ok
    p = model.params
    assert P.min() >= -1e-9 and P.max() <= p.max_power_W + 1e-9
    assert dT.max() <= p.supply.max_temperature_C - p.environment.ambient_C + 1e-9
    h = 1 / f / K
    w = 2 * math.pi * f
    x0 = model.rest_state(theta, 0.0)
    x0[3] = w  # dphi
    x0[4:] += dT[0]
    periods = 3
    res = simulate(model, np.tile(P, (periods, 1)), periods / f, x0=x0, dt=h, method="rk4")
    late = res.t > 1 / f
    assert np.max(np.abs(np.degrees(res.theta[late] - theta))) < 0.05
    dphi = np.angle(np.exp(1j * (res.phi[late] - w * res.t[late])))
    assert np.max(np.abs(np.degrees(dphi))) < 1.0


def test_infeasible_just_above_the_limit(model: WristModel) -> None:
    theta = math.radians(3.0)
    f = circle_frequency_limit(model, theta, rel_tol=0.005)
    assert circle_is_feasible(model, theta, 0.99 * f)
    assert not circle_is_feasible(model, theta, 1.05 * f)


def test_audit_of_paper_says_the_claims_fail(paper_params) -> None:  # noqa: ANN001
    a = audit(paper_params)
    assert a.thermal_time_constant_s == pytest.approx(35.05, abs=0.01)
    assert a.reach_max_deg < 10 and a.reach_full_circle_deg < 9
    assert a.circle_frequency_limit_Hz == 0.0
    assert not any(a.claims.values())
    # the best direction lies between two TCAs, both held at T_max: 2 lambda (T_max - T_amb)
    assert a.hold_power_at_reach_W == pytest.approx(2 * 0.0235 * 125, abs=0.05)
