"""Lagrangian dynamics: inertia, symmetry, equilibria, energy, thermal response."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from tcawrist import params
from tcawrist.model import WristModel
from tcawrist.model import kinematics as kin
from tcawrist.model.lagrangian import LEG_ANGLES_RAD, Coords, build, constants
from tcawrist.sim import simulate
from tcawrist.sim.integrators import IntegrationError, IntervalIntegrator

TH = np.radians(np.linspace(0.0, 60.0, 13))
PH = np.radians(np.arange(0.0, 360.0, 15.0))
#: bound on cond(M) in the tilt coordinates over theta in [0, 60°] (measured: 1.43)
COND_BOUND = 1.5


def test_mass_matrix_spd_symmetric_and_well_conditioned(model: WristModel) -> None:
    worst = 0.0
    for th in TH:
        for ph in PH:
            Mt = model.mass_matrix_tilt(*kin.tilt_from_pose(th, ph))
            assert np.allclose(Mt, Mt.T, rtol=0, atol=1e-15)
            worst = max(worst, np.linalg.cond(Mt))
            if th > 0:
                Mp = model.mass_matrix(th, ph)
                assert np.allclose(Mp, Mp.T, atol=1e-15)
                assert np.linalg.eigvalsh(Mp).min() > 0
    assert worst < COND_BOUND


def test_polar_mass_matrix_degenerates_at_theta_zero(model: WristModel) -> None:
    M0 = model.mass_matrix(0.0, 0.7)
    assert M0[1, 1] == pytest.approx(0.0, abs=1e-18)
    assert M0[0, 0] > 1e-4
    # straight wrist: (M + payload) (h^2 + r^2)/4 from the plate, plus the legs
    p = model.params
    plate = (
        p.mass.plate_mass_kg * (p.geometry.plate_distance_m**2 + p.geometry.plate_radius_m**2) / 4
    )
    assert plate < M0[0, 0] < 1.5 * plate


def test_tilt_matches_polar_via_chain_rule(model: WristModel) -> None:
    """The polar mass matrix built directly from the polar Lagrangian = J^T M_tilt J."""
    e = build(constants(model.params), Coords.POLAR)
    f = ca.Function("M", [e.q], [e.mass])
    for th, ph in [(0.3, 0.2), (0.9, 4.0), (0.05, 1.6)]:
        assert np.allclose(np.asarray(f([th, ph])), model.mass_matrix(th, ph), rtol=1e-10,
                           atol=1e-16)


def test_120_degree_symmetry(model: WristModel) -> None:
    for th in TH[1:]:
        for ph in PH:
            a = model.mass_matrix(th, ph)
            b = model.mass_matrix(th, ph + 2 * math.pi / 3)
            assert np.allclose(a, b, rtol=1e-12, atol=1e-16)
    x = model.rest_state(0.3, 0.4)
    x[4:] = [60.0, 40.0, 30.0]
    y = model.rest_state(0.3, 0.4 + 2 * math.pi / 3)
    y[4:] = [30.0, 60.0, 40.0]  # TCA i+1 now plays TCA i's role
    dx, dy = model.dynamics(x, np.zeros(3)), model.dynamics(y, np.zeros(3))
    assert np.allclose(dx[:4], dy[:4], rtol=1e-10, atol=1e-12)


def test_rest_is_a_stable_equilibrium(model: WristModel) -> None:
    x0 = model.to_internal(model.rest_state())
    f0 = model.dynamics_internal(x0, np.zeros(3))
    assert np.max(np.abs(f0)) < 1e-12
    J = np.zeros((7, 7))
    for j in range(7):
        e = np.zeros(7)
        e[j] = 1e-6
        J[:, j] = (
            model.dynamics_internal(x0 + e, np.zeros(3))
            - model.dynamics_internal(x0 - e, np.zeros(3))
        ) / 2e-6
    ev = np.linalg.eigvals(J)
    assert ev.real.max() < 0
    # the lightly damped mechanical mode: a few hertz
    f_mech = np.abs(ev.imag).max() / (2 * math.pi)
    assert 4.0 < f_mech < 10.0


@pytest.mark.parametrize("i", [0, 1, 2])
@pytest.mark.parametrize("phi0_deg", [0.0, 135.0, 300.0])
def test_heating_one_tca_bends_toward_it(model: WristModel, i: int, phi0_deg: float) -> None:
    x0 = model.rest_state(0.0, math.radians(phi0_deg))
    u = np.zeros(3)
    u[i] = 3.0
    res = simulate(model, u[None, :].repeat(100, axis=0), 10.0, x0=x0, method="rk4")
    target = kin.TCA_ANGLES_RAD[i]
    assert math.degrees(res.theta[-1]) > 1.0
    assert abs(math.degrees(np.angle(np.exp(1j * (res.phi[-1] - target))))) < 0.5
    L = model.lengths(res.theta[-1], res.phi[-1])
    assert L[i] < model.params.geometry.plate_distance_m


def _potential_tx0(p: params.WristParams, ty: float, dT1: float) -> float:
    """Independent numpy potential for a bend in the phi = 90° plane (tx = 0)."""
    g, h, r = p.environment.gravity_m_per_s2, p.geometry.plate_distance_m, p.geometry.plate_radius_m
    l2, d0, m = p.geometry.long_link_length_m, p.link_rest_angle_rad, p.mass.link_mass_kg
    w = math.sqrt(1 - ty * ty)
    V = p.mass.plate_mass_kg * g * h * w
    for beta in LEG_ANGLES_RAD:
        gam = beta - math.pi / 2
        ax, ay = ty * math.sin(gam), ty * math.cos(gam)
        d1, d2 = math.atan2(ax, w), math.asin(-ay)
        V += m * g * l2 / 2 * math.cos(d1) * math.cos(d2 + d0)
    k, c, L0 = p.tca.stiffness_N_per_m, p.tca.thermal_force_N_per_K, p.tca.rest_length_m
    for j, a in enumerate(kin.TCA_ANGLES_RAD):
        L = h - 2 * r * ty * math.sin(a)
        dT = dT1 if j == 0 else 0.0
        V += 0.5 * k * (L - L0 + c * dT / k) ** 2
    return V


def test_single_tca_steady_state_matches_static_balance(model: WristModel) -> None:
    p = model.params
    P = 2.0
    dT = P / p.tca.conductance_W_per_K
    ty_static = minimize_scalar(
        lambda ty: _potential_tx0(p, ty, dT),
        bounds=(0, 0.5),
        method="bounded",
        options={"xatol": 1e-12},
    ).x
    # linear estimate without gravity: ty = c dT / (3 r k)
    assert ty_static == pytest.approx(
        p.tca.thermal_force_N_per_K
        * dT
        / (3 * p.geometry.plate_radius_m * p.tca.stiffness_N_per_m),
        rel=0.05,
    )
    x0 = model.rest_state()
    x0[4] += dT  # start at the thermal steady state; let the mechanics settle
    res = simulate(model, lambda t: [P, 0, 0], 40.0, x0=x0)
    assert res.temperatures[-1, 0] == pytest.approx(x0[4], abs=1e-6)
    ty_sim = math.sin(res.theta[-1] / 2) * math.sin(res.phi[-1])
    assert ty_sim == pytest.approx(ty_static, rel=1e-5)
    assert math.degrees(res.phi[-1]) == pytest.approx(90.0, abs=1e-6)


def test_thermal_time_constant(model: WristModel) -> None:
    p = model.params
    tau = p.thermal_time_constant_s
    P = 1.5
    res = simulate(model, lambda t: [P, 0, 0], round(tau, 1), dt=0.1, method="rk4")
    rise = res.temperatures[:, 0] - p.environment.ambient_C
    k = int(round(tau / 0.1))
    expected = P / p.tca.conductance_W_per_K * (1 - math.exp(-res.t[k] / tau))
    assert rise[k] == pytest.approx(expected, rel=1e-9)
    ada = simulate(model, lambda t: [P, 0, 0], round(tau, 1), dt=0.1)
    assert ada.temperatures[k, 0] - p.environment.ambient_C == pytest.approx(expected, rel=1e-5)
    assert rise[k] / (P / p.tca.conductance_W_per_K) == pytest.approx(1 - math.exp(-1), abs=2e-3)


#: measured energy drift over 10 s with b = 0 (adaptive, rtol 1e-10): ~1e-9 J
ENERGY_DRIFT_J = 1e-7


def test_energy_conserved_without_damping(paper_params: params.WristParams) -> None:
    p = paper_params.replace(tca={"damping_N_s_per_m": 0.0})
    m = WristModel(p)
    x0 = m.rest_state(math.radians(12), math.radians(40))
    x0[3] = 0.5  # swirl
    integ = IntervalIntegrator(m, 0.1, "adaptive", rtol=1e-10, atol=1e-13)
    X = m.to_polar(integ.run(m.to_internal(x0), np.zeros((100, 3))))
    E = np.array([m.energy(x) for x in X])
    E0 = m.energy(x0)
    assert np.max(np.abs(E - E0)) < ENERGY_DRIFT_J
    # the motion is not trivial: energy moves between kinetic and potential
    assert np.ptp(X[:, 0]) > math.radians(5)


def test_simulation_from_theta_zero_three_heated_no_nan(model: WristModel) -> None:
    u = np.array([3.0, 1.0, 2.0])
    for method in ("adaptive", "rk4"):
        res = simulate(model, lambda t: u, 60.0, method=method)
        assert np.all(np.isfinite(res.x))
        assert res.theta[-1] > math.radians(1)


def test_passes_through_theta_zero(model: WristModel) -> None:
    x0 = model.rest_state(math.radians(5), math.radians(270))  # bent away from TCA 1
    res = simulate(model, lambda t: [3.0, 0.0, 0.0], 20.0, x0=x0, dt=0.01)
    assert np.all(np.isfinite(res.x))
    assert res.theta.min() < math.radians(0.5)  # swings through the straight pose
    assert abs(math.degrees(res.phi[-1]) - 90.0) < 0.5


def test_printed_variant_is_ill_posed_near_theta_zero(
    paper_model: WristModel, model: WristModel
) -> None:
    """Printed delta_2 = arctan(tan(phi) sin(theta)): link inertia blows up near phi = 90°."""
    near = paper_model.mass_matrix(math.radians(1), math.radians(89.9))
    far = paper_model.mass_matrix(math.radians(1), math.radians(0))
    assert near[1, 1] > 1000 * far[1, 1]
    assert model.mass_matrix(math.radians(1), math.radians(89.9))[1, 1] < 1e-6
    x0 = paper_model.rest_state(math.radians(1), math.radians(30))
    with pytest.raises(IntegrationError, match="adaptive integrator failed"):
        simulate(paper_model, lambda t: [1.0, 0, 0], 1.0, x0=x0)


def test_printed_and_derived_plate_energy_agree_on_theta(paper_params: params.WristParams) -> None:
    """With massless links, M_theta_theta agrees; M_phi_phi differs by the printed r^2 term."""
    p = paper_params.replace(mass={"link_mass_kg": 1e-12, "link_inertia_kg_m2": (1e-15,) * 3})
    d = WristModel(p)
    pr = WristModel(p, plate="paper")
    M, h, r = p.mass.plate_mass_kg, p.geometry.plate_distance_m, p.geometry.plate_radius_m
    for th in np.radians([5.0, 20.0, 45.0]):
        a, b = d.mass_matrix(th, 0.3), pr.mass_matrix(th, 0.3)
        assert a[0, 0] == pytest.approx(b[0, 0], rel=1e-6)
        s = math.sin(th / 2)
        assert a[1, 1] == pytest.approx(
            M / 4 * (4 * h * h * s * s + 4 * r * r * s * s * (1 + s * s)), rel=1e-6
        )
        assert b[1, 1] == pytest.approx(
            M / 4 * (r * r * (1 + math.cos(th) ** 2) + 4 * h * h * s * s), rel=1e-6
        )
