"""The arm plant: the plant interface over the coupled model, IMUs per module, on the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.arm_params import load_arm, uniform_arm
from tcawrist.control.arm_pid import ArmPid
from tcawrist.control.arm_references import make_arm_reference
from tcawrist.control.arm_safety import ArmThermalGuard
from tcawrist.control.loop import run_closed_loop
from tcawrist.control.references import Circle
from tcawrist.interfaces import Plant
from tcawrist.model.arm import ArmModel
from tcawrist.model.wrist import WristModel
from tcawrist.sim import ImuModel
from tcawrist.sim.arm_plant import ArmPlant, arm_internal_state, arm_polar_state
from tcawrist.sim.plant import SimulatedPlant


@pytest.fixture(scope="module")
def arm3() -> ArmModel:
    return ArmModel(load_arm("arm3"))


def test_spec_and_interface(arm3: ArmModel) -> None:
    plant = ArmPlant(arm3)
    assert isinstance(plant, Plant)
    s = plant.spec
    assert (s.n_modules, s.n_channels) == (3, 9)
    # 3/2/1 TCAs per side: P_max scales with the count (R / n on the same supply)
    p1 = params.load("mini").max_power_W
    assert np.allclose(s.max_power_W, np.repeat([3 * p1, 2 * p1, p1], 3))
    m = plant.reset()
    assert m.shape == (6,) and np.all(m == 0.0)
    applied = plant.apply(np.full(9, 100.0))
    assert np.allclose(applied, s.max_power_W)  # clipped to P_max
    with pytest.raises(ValueError, match="9 finite powers"):
        plant.apply(np.zeros(3))
    with pytest.raises(ValueError, match="9 finite powers"):
        plant.apply(np.full(9, np.nan))


def test_polar_state_round_trip_and_the_wrist_layout(arm3: ArmModel) -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-0.3, 0.3, 6), rng.normal(0, 1, 6),
                            rng.uniform(25, 100, 9)])
        xp = arm_polar_state(arm3, x)
        assert np.allclose(arm_internal_state(arm3, xp), x, atol=1e-13)
        assert np.allclose(xp[:6], arm3.measurement(x), atol=1e-14)


def test_one_module_plant_equals_the_wrist_plant() -> None:
    """Same steps, same model: the arm plant of one module is the wrist's plant."""
    w = params.load("mini")
    wp = SimulatedPlant(WristModel(w), 0.1, method="rk4", substeps=20)
    ap = ArmPlant(ArmModel(uniform_arm(1, w)), 0.1, method="rk4", substeps=20)
    x0 = WristModel(w).rest_state(0.1, 1.0)
    assert np.allclose(wp.reset(x0), ap.reset(x0), atol=1e-15)
    for k in range(30):
        u = np.array([1.5, 0.2, 0.7]) if k < 15 else np.array([0.0, 2.0, 0.3])
        wp.apply(u)
        ap.apply(u)
        mw, ma = wp.advance(), ap.advance()
        assert np.allclose(mw, ma, atol=1e-11)
    assert np.allclose(wp.state, ap.state, atol=1e-10)
    assert ap.t == pytest.approx(wp.t)


def test_imu_per_module_noise_and_latency(arm3: ArmModel) -> None:
    plant = ArmPlant(arm3, imu=ImuModel(noise_deg=0.5), seed=4)
    a = plant.reset()
    b = plant.reset()
    assert np.array_equal(a, b)  # reseeded on reset
    assert np.all(a[0::2] > 0)  # noisy theta of a straight arm
    # independent streams per module
    assert len({round(float(v), 12) for v in a[0::2]}) == 3
    lat = ArmPlant(arm3, imu=[ImuModel(latency_steps=2)] * 3)
    lat.reset()
    seen = [lat.step(np.r_[np.full(3, 0.0), [8.0, 0.0, 0.0], np.zeros(3)]) for _ in range(3)]
    true = lat.model.measurement(lat.x_internal)
    assert np.allclose(seen[0], 0.0)  # two periods late
    assert not np.allclose(seen[2], true)
    with pytest.raises(ValueError, match="IMU models"):
        ArmPlant(arm3, imu=[ImuModel()] * 2)


def test_settled_state_is_an_equilibrium_of_the_twin() -> None:
    w = params.load("mini").replace(twin={"stiffness_scale": [1.03, 0.97, 1.0]})
    arm = load_arm("arm3")
    arm = arm.with_modules([type(m)(w.replace(tca={"count_per_side": m.count_per_side}),
                                    m.source, m.base_mass_kg, m.mounted_mass_kg,
                                    m.tca_mass_kg) for m in arm.modules])
    plant = ArmPlant(ArmModel(arm))
    x0 = plant.settled_state()
    assert np.max(x0[0:6:2]) > math.radians(0.05)  # not straight
    m0 = plant.reset(x0)
    m1 = plant.step(np.zeros(9))
    assert np.abs(m1 - m0).max() < 1e-6  # stays there


def test_the_arm_plant_on_the_loop(arm3: ArmModel) -> None:
    arm = arm3.params
    ref = make_arm_reference("circle", arm, lead_in_s=2.0, period_s=30.0)
    plant = ArmPlant(arm3)
    res = run_closed_loop(ArmPid(arm), plant, ref, 6.0, guard=ArmThermalGuard(arm, 0.1))
    assert res.completed and not res.events
    assert res.x.shape == (61, 21) and res.measurement.shape == (61, 6)
    assert res.reference.shape == (61, 6) and res.u.shape == (61, 9)
    th, ph = ref.at(res.t)
    assert np.allclose(res.reference[:, 0::2], th) and np.allclose(res.reference[:, 1::2], ph)
    cols = res.columns()
    for m in (1, 2, 3):
        for c in (f"theta{m}_deg", f"dphi{m}_deg_s", f"meas_theta{m}_deg",
                  f"ref_theta{m}_deg", f"ref_phi{m}_deg"):
            assert c in cols
    assert "ref_theta_deg" not in cols and "T9_C" in cols and "P9_req_W" in cols
    assert np.allclose(cols["T9_C"], res.x[:, 20])
    assert np.max(res.u) > 0  # it heats
    assert res.summary()["max_temperature_C"] > 25.0
    # the observer rows carry the same columns as the log
    rows: list[dict[str, float]] = []

    class Obs:
        def on_period(self, row: dict[str, float]) -> None:
            rows.append(row)

    res2 = run_closed_loop(ArmPid(arm), ArmPlant(arm3), ref, 1.0,
                           guard=ArmThermalGuard(arm, 0.1), observers=[Obs()])
    assert set(rows[0]) == set(res2.columns())
    assert rows[3]["ref_theta2_deg"] == pytest.approx(res2.columns()["ref_theta2_deg"][3])


def test_a_one_module_reference_drives_every_module_alike(arm3: ArmModel) -> None:
    arm = arm3.params
    res = run_closed_loop(ArmPid(arm), ArmPlant(arm3), Circle(radius_rad=0.1), 0.5,
                          guard=ArmThermalGuard(arm, 0.1))
    assert np.allclose(res.reference[:, 0::2], 0.1)
