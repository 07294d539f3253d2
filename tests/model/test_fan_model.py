"""Fans in the one CasADi model: the law of model/fan.py, the lag, the twin's coupling."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.model import WristModel
from tcawrist.model.fan import LINEAR_BELOW, FanModel, mixing_matrix, shape
from tcawrist.model.lagrangian import FanLayout
from tcawrist.model.wrist import Variant
from tcawrist.params import FanParams, FanPlacement, ParameterError, loads, to_toml, twin_fan


@pytest.fixture(scope="module")
def base() -> params.WristParams:
    return params.load("calibrated")


@pytest.fixture(scope="module")
def fan_params(base: params.WristParams) -> params.WristParams:
    return base.replace(fan=FanParams(max_gain=1.5))


@pytest.fixture(scope="module")
def fan_model(fan_params: params.WristParams) -> WristModel:
    return WristModel(fan_params)


def _tdot_numpy(p: params.WristParams, T: np.ndarray, P: np.ndarray, speeds: np.ndarray
                ) -> np.ndarray:
    """Eq. (1) with the fan multiplier of FanModel (numpy), independent of CasADi."""
    lam, cth, amb = (np.asarray(p.effective_tca()["lam"]), np.asarray(p.effective_tca()["C_th"]),
                     p.environment.ambient_C)
    kappa = p.twin.convection_per_K
    fan = FanModel.of(p)
    m = fan.fan_multiplier(speeds)
    return (P - lam * (1 + kappa * (T - amb)) * m * (T - amb)) / cth


def test_sizes_and_no_fans_is_the_plain_model(base: params.WristParams,
                                              fan_model: WristModel) -> None:
    plain = WristModel(base)
    assert (plain.n_x, plain.n_u, plain.n_fans) == (7, 3, 0)
    assert plain.p_full is plain.p and plain.variant.tag == "derived_derived"
    assert (fan_model.n_x, fan_model.n_u, fan_model.n_fans) == (10, 6, 3)
    assert np.array_equal(fan_model.p, plain.p)  # the Lagrangian's constants are the same
    assert fan_model.p_full.size == plain.p.size + 3 + 1 + 1 + 9
    for fan, sizes in ((FanParams(placement=FanPlacement.SHARED), (8, 4)),
                       (FanParams(spin_up_s=0.0), (7, 6))):  # no lag: the speed is the duty
        v = Variant(fans=FanLayout.of(base.replace(fan=fan)))
        assert (v.n_x, v.n_u) == sizes


@pytest.mark.slow
def test_shared_and_instant_fans_compile_and_cool() -> None:
    """The other two fan layouts (each a compiled library of its own: slow once)."""
    from tcawrist.sim import SimulatedPlant

    base = params.load("calibrated")
    for fan in (FanParams(placement=FanPlacement.SHARED, max_gain=1.0),
                FanParams(spin_up_s=0.0, max_gain=1.0)):
        m = WristModel(base.replace(fan=fan))
        plant = SimulatedPlant(m, method="rk4")
        plant.reset()
        on = np.r_[2.0, 2.0, 2.0, np.ones(m.n_fans)]
        for _ in range(3000):
            plant.apply(on)
            plant.advance()
        lam = np.asarray(base.effective_tca()["lam"])
        np.testing.assert_allclose(plant.state[4:7] - 25.0, 2.0 / (2.0 * lam), rtol=1e-6)
        assert plant.spec.n_channels == 3 + m.n_fans


def test_casadi_conductance_is_the_fan_models_law(fan_params: params.WristParams,
                                                  fan_model: WristModel) -> None:
    rng = np.random.default_rng(3)
    for p in (fan_params, dataclasses.replace(fan_params, fan=twin_fan(fan_params.fan),
                                              twin=params.load("twin").twin)):
        m = WristModel(p)
        for _ in range(40):
            x = m.rest_state(rng.uniform(0, 0.5), rng.uniform(0, 2 * math.pi))
            x[4:7] = 25 + rng.uniform(0, 120, 3)
            s = rng.uniform(0, 1, 3) * (rng.random(3) > 0.2)  # some fans exactly off
            x[7:] = s
            P = rng.uniform(0, 7, 3)
            v = rng.uniform(0, 1, 3)
            d = m.dynamics(x, np.r_[P, v])
            np.testing.assert_allclose(d[4:7], _tdot_numpy(p, x[4:7], P, s), rtol=1e-12)
            np.testing.assert_allclose(d[7:], (v - s) / p.fan.spin_up_s, rtol=1e-12)


def test_fans_off_equal_no_fans_bit_for_bit_in_the_simulator(
        base: params.WristParams, fan_model: WristModel) -> None:
    from tcawrist.sim import SimulatedPlant

    rng = np.random.default_rng(4)
    U = rng.uniform(0, 5, (150, 3))
    for method, exact in (("rk4", True), ("adaptive", False)):
        a = SimulatedPlant(WristModel(base), method=method)
        b = SimulatedPlant(fan_model, method=method)
        a.reset()
        b.reset()
        for u in U:
            a.apply(u)
            b.apply(np.r_[u, 0.0, 0.0, 0.0])
            a.advance()
            b.advance()
        if exact:
            assert np.array_equal(a.state, b.state)
        else:  # CVODES error control sees three more states: within its tolerance
            keep = [0, 1, 4, 5, 6]  # pose and temperatures; the rates are ~1e-2 rad/s
            np.testing.assert_allclose(a.state[keep], b.state[keep], rtol=1e-7)
            np.testing.assert_allclose(a.state[2:4], b.state[2:4], atol=1e-5)
        assert np.all(np.abs(b.fan_speeds) < 1e-20)  # CVODES: round-off around 0


def test_steady_temperature_and_spin_up_with_a_fan(fan_params: params.WristParams,
                                                   fan_model: WristModel) -> None:
    from tcawrist.sim import SimulatedPlant

    plant = SimulatedPlant(fan_model, method="rk4")
    plant.reset()
    P, v = np.array([2.0, 2.0, 2.0]), np.array([1.0, 0.25, 0.0])
    tau = fan_params.fan.spin_up_s
    plant.apply(np.r_[P, v])
    plant.advance()  # 0.1 s: the first-order lag (RK4 at 5 ms: 1e-10)
    np.testing.assert_allclose(plant.fan_speeds, v * (1 - math.exp(-0.1 / tau)), rtol=1e-9)
    for _ in range(2999):  # 300 s: > 16 still-air time constants
        plant.apply(np.r_[P, v])
        plant.advance()
    lam = np.asarray(fan_params.effective_tca()["lam"])
    g = 1.5 * np.sqrt(v)
    np.testing.assert_allclose(plant.state[4:7] - 25.0, P / (lam * (1 + g)), rtol=1e-6)
    # the fan-on TCA runs at 1/(1 + g_max) of the passive rise
    assert (plant.state[4] - 25) / (plant.state[6] - 25) == pytest.approx(1 / 2.5, rel=1e-6)


def test_shape_law_is_continuous_monotone_and_exact_at_the_ends() -> None:
    for m in (0.3, 0.5, 1.0):
        s = np.linspace(0, 1, 20001)
        g = shape(s, m)
        assert g[0] == 0.0 and g[-1] == 1.0
        assert np.all(np.diff(g) > 0)
        np.testing.assert_allclose(shape(np.array([0.25, 0.7]), m), [0.25 ** m, 0.7 ** m],
                                   rtol=1e-15)
        below = LINEAR_BELOW * (1 - 1e-12)
        assert shape(below, m) == pytest.approx(LINEAR_BELOW ** m, rel=1e-9)
    import casadi as ca
    sym = ca.SX.sym("s")
    f = ca.Function("g", [sym], [shape(sym, 0.5), ca.jacobian(shape(sym, 0.5), sym)])
    val, slope = (float(v) for v in f(0.0))
    assert val == 0.0 and math.isfinite(slope) and slope == pytest.approx(LINEAR_BELOW ** -0.5)
    assert float(f(0.36)[0]) == pytest.approx(0.6, rel=1e-15)


def test_mixing_conserves_flow_and_the_twin_couples_neighbours(
        fan_params: params.WristParams) -> None:
    W = mixing_matrix(FanPlacement.PER_TCA, 0.05)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(np.diag(W), 0.9)
    assert np.array_equal(mixing_matrix(FanPlacement.SHARED), np.ones((3, 1)))
    tw = twin_fan(fan_params.fan)
    assert tw.neighbour_fraction == params.TWIN_FAN_NEIGHBOUR_FRACTION > 0
    assert tw.gain_scale == params.TWIN_FAN_GAIN_SCALE
    fan = FanModel.of(tw)
    m = fan.fan_multiplier([1.0, 0.0, 0.25])
    c = tw.neighbour_fraction
    k = 1.5 * np.asarray(tw.gain_scale)
    # the coupling shares each fan's gain: own 1 - 2c, each neighbour c
    want = 1 + k * np.array([(1 - 2 * c) + c * 0.5, c + c * 0.5, c + (1 - 2 * c) * 0.5])
    np.testing.assert_allclose(m, want, rtol=1e-15)
    np.testing.assert_allclose(fan.fan_multiplier([1.0, 1.0, 1.0]), 1 + k, rtol=1e-15)
    assert np.array_equal(fan.fan_multiplier(np.zeros(3)), np.ones(3))
    shared = twin_fan(FanParams(placement=FanPlacement.SHARED))
    assert shared.neighbour_fraction == 0.0


def test_twin_fan_keys_round_trip_and_errors(fan_params: params.WristParams) -> None:
    p = dataclasses.replace(fan_params, fan=twin_fan(fan_params.fan))
    assert loads(to_toml(p)) == p
    for bad, key in [("gain_scale = [1, 1]", "fan.gain_scale"),
                     ("gain_scale = [1, -1, 1]", "fan.gain_scale"),
                     ("neighbour_fraction = 0.5", "fan.neighbour_fraction")]:
        with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
            loads(to_toml(params.load("calibrated")) + f"\n[fan]\n{bad}\n")
