"""Arm control: PID per module (= the wrist's on one module), whole-arm NMPC bounds and
fallbacks, references and their IK, the arm metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.arm_params import load_arm, uniform_arm
from tcawrist.control.arm_metrics import arm_metrics, tip_positions
from tcawrist.control.arm_nmpc import ArmNmpc, ArmNmpcConfig, ArmThermalEkf
from tcawrist.control.arm_pid import ArmPid
from tcawrist.control.arm_references import (
    EqualBendIk,
    JointReference,
    make_arm_reference,
    reach_check,
)
from tcawrist.control.arm_safety import ArmThermalGuard
from tcawrist.control.base import Reference, Status
from tcawrist.control.loop import run_closed_loop
from tcawrist.control.pid import PidController, PidGains
from tcawrist.control.references import Circle
from tcawrist.control.safety import ThermalGuard
from tcawrist.model import kinematics as kin
from tcawrist.model.arm import ArmModel
from tcawrist.model.wrist import WristModel
from tcawrist.sim.arm_plant import ArmPlant
from tcawrist.sim.plant import SimulatedPlant


@pytest.fixture(scope="module")
def arm3() -> ArmModel:
    return ArmModel(load_arm("arm3"))


# --------------------------------------------------------------------------- PID
@pytest.mark.parametrize("gains", [PidGains(), PidGains.tuned()], ids=["paper", "tuned"])
def test_pid_per_module_on_one_module_reproduces_the_wrist_pid(gains: PidGains) -> None:
    """Bit for bit on the same inputs, and the same closed loop on the same plant."""
    w = params.load("mini")
    wrist = PidController(WristModel(w), gains)
    arm = ArmPid(uniform_arm(1, w), gains)
    rng = np.random.default_rng(5)
    for k in range(40):
        meas = (float(rng.uniform(0, 0.3)), float(rng.uniform(0, 2 * math.pi)))
        ref = Reference(float(rng.uniform(0, 0.3)), float(rng.uniform(0, 2 * math.pi)))
        a, b = wrist(0.1 * k, meas, ref), arm(0.1 * k, np.array(meas), ref)
        assert np.array_equal(a.u, b.u)
    ref = Circle(radius_rad=math.radians(10), period_s=20.0)
    wm = WristModel(w)
    r1 = run_closed_loop(PidController(wm, gains), SimulatedPlant(wm, method="rk4"), ref, 8.0,
                         guard=ThermalGuard(w, 0.1))
    r2 = run_closed_loop(ArmPid(uniform_arm(1, w), gains),
                         ArmPlant(ArmModel(uniform_arm(1, w)), substeps=20), ref, 8.0,
                         guard=ArmThermalGuard(uniform_arm(1, w), 0.1))
    assert np.max(r1.u) > 0.5
    # the two plants agree to rounding (1e-12 per step); the paper's gains (48 W/mm)
    # amplify that to ~1e-9 W over 80 periods
    assert np.allclose(r1.u, r2.u, atol=1e-6, rtol=0)
    assert np.allclose(r1.x, r2.x, atol=1e-6, rtol=0)
    assert r1.columns().keys() == r2.columns().keys()


def test_pid_per_module_uses_each_module_geometry_and_limits(arm3: ArmModel) -> None:
    pid = ArmPid(arm3.params)
    plant = ArmPlant(arm3)
    pid.attach(plant.spec)
    assert np.allclose(np.concatenate([c.p_max for c in pid.modules]), plant.spec.max_power_W)
    ref = Reference(np.full(3, 0.3), np.zeros(3))
    rec = pid(0.0, np.zeros(6), ref)
    assert rec.u.shape == (9,)
    # bending toward phi = 0 shortens TCA 2 and 3 sides less than TCA 1's: per module the
    # same pattern, saturated at that module's own P_max
    u = rec.u.reshape(3, 3)
    assert np.all(u <= plant.spec.max_power_W.reshape(3, 3) + 1e-12)
    assert np.all(np.argmax(u, axis=1) == np.argmax(u[0]))
    with pytest.raises(ValueError, match="gain sets"):
        ArmPid(arm3.params, [PidGains()] * 2)


# --------------------------------------------------------------------------- references
def test_equal_bend_ik_puts_the_tip_on_the_path(arm3: ArmModel) -> None:
    ref = make_arm_reference("square", arm3.params, lead_in_s=5.0)
    t = np.linspace(0, ref.duration, 23)
    th, ph = ref.at(t)
    assert th.shape == (23, 3) and ph.shape == (23, 3)
    assert np.allclose(th, th[:, :1]) and np.allclose(ph, ph[:, :1])  # equal bends
    tips = tip_positions(arm3, np.stack([th, ph], -1).reshape(23, 6))
    assert np.abs(tips[:, :2] - ref.tip_xy(t)).max() < 1e-12
    assert np.allclose(ref.tip_xy(np.linspace(0, 5, 4)), ref.tip_xy(0.0))  # lead-in holds
    th0, _ = ref.at(3.0)
    assert th0.shape == (3,)
    ik = EqualBendIk.of(arm3.params)
    with pytest.raises(ValueError, match="beyond"):
        ik.solve(np.array([ik.max_radius_m * 1.01, 0.0]))
    with pytest.raises(ValueError, match="unknown option"):
        make_arm_reference("circle", arm3.params, radius_deg=3)
    with pytest.raises(ValueError, match="unknown arm trajectory"):
        make_arm_reference("star", arm3.params)
    assert make_arm_reference("circle", arm3.params, radius_mm=20).path.radius_m == 0.02


def test_reach_check(arm3: ArmModel) -> None:
    assert reach_check(arm3, make_arm_reference("circle", arm3.params)).ok
    far = JointReference((0.6, 0.6, 0.6), (0.0, 0.0, 0.0))  # 34° per module
    rep = reach_check(arm3, far, samples=3)
    assert not rep.ok and rep.worst_temperature_C > rep.limit_C
    assert "out of reach" in rep.messages[0]


# --------------------------------------------------------------------------- NMPC
def _hot_reference() -> JointReference:
    """Beyond the reach of the mount module: the NMPC must sit on T_max."""
    return JointReference((0.8, 0.6, 0.6), (1.0, 1.0, 1.0), 40.0)


def test_nmpc_never_violates_its_bounds(arm3: ArmModel) -> None:
    arm = arm3.params
    ctl = ArmNmpc(arm3, ArmNmpcConfig(estimator="open_loop"))
    plant = ArmPlant(arm3)
    guard = ArmThermalGuard(arm, 0.1)
    res = run_closed_loop(ctl, plant, _hot_reference(), 25.0, guard=guard)
    assert res.completed and not res.events and res.fallbacks == 0
    p_max = plant.spec.max_power_W
    assert np.all(res.u_requested >= 0) and np.all(res.u_requested <= p_max + 1e-12)
    # the open-loop estimate is the guard's model: the NMPC's plan already keeps T_max
    assert guard.clip_count == 0
    t_max = arm.modules[0].wrist.supply.max_temperature_C
    assert np.max(res.temperature_estimate) <= t_max + 1e-6
    assert np.max(res.temperature_estimate) > t_max - 2.0  # the bound was active
    assert np.max(res.x[:, 12:]) <= t_max + 1e-6  # nominal plant: the true temperatures too


def test_nmpc_with_ekf_bounds_and_fallbacks(arm3: ArmModel) -> None:
    fails = {0.0, 1.0, 1.1}
    ctl = ArmNmpc(arm3, failure=lambda t: round(t, 6) in fails)
    res = run_closed_loop(ctl, ArmPlant(arm3), _hot_reference(), 4.0,
                          guard=ArmThermalGuard(arm3.params, 0.1))
    st = res.status
    assert st[0] is Status.FALLBACK_ZERO and np.all(res.u_requested[0] == 0)
    assert st[10] is Status.FALLBACK_SHIFTED and st[11] is Status.FALLBACK_SHIFTED
    assert st[5] is Status.OK and st[12] is Status.OK
    assert np.all(res.u_requested >= 0)
    assert np.all(res.u_requested <= ArmPlant(arm3).spec.max_power_W + 1e-12)


def test_nmpc_tracks_the_tip(arm3: ArmModel) -> None:
    arm = arm3.params
    ref = make_arm_reference("circle", arm, lead_in_s=15.0, period_s=60.0)
    res = run_closed_loop(ArmNmpc(arm3), ArmPlant(arm3), ref, 30.0,
                          guard=ArmThermalGuard(arm, 0.1))
    m = arm_metrics(res, arm3, 15.0)
    assert m.tip_rmse_mm < 1.5 and m.source == "true state"
    assert len(m.modules) == 3 and m.n_samples == 151
    assert res.status_counts()["ok"] == 300


def test_nmpc_on_one_module(arm3: ArmModel) -> None:
    one = ArmModel(uniform_arm(1, "mini"))
    res = run_closed_loop(ArmNmpc(one), ArmPlant(one), Circle(radius_rad=0.15), 3.0,
                          guard=ArmThermalGuard(one.params, 0.1))
    assert res.completed and not res.events and np.max(res.u) > 0


def test_ekf_recovers_differential_temperatures(arm3: ArmModel) -> None:
    T_true = arm3.ambient_C + np.array([50, 0, 10, 0, 30, 0, 20, 0, 0.0])
    q = arm3.static_equilibrium(T_true)
    meas = arm3.measurement(np.concatenate([q, np.zeros(6), T_true]))
    ekf = ArmThermalEkf(arm3, 0.1, initial_std_K=20.0)
    hold = ekf.thermal.lam * (T_true - arm3.ambient_C)  # keeps T_true where it is
    T = ekf.update(None, meas)
    for _ in range(100):  # 10 s, against a thermal time constant of 18 s
        T = ekf.update(hold, meas)
    _, _, B, _, _ = arm3._f("statics")(q, T_true, arm3.p)
    B = np.asarray(B)
    # the pose-relevant (differential) part of the error is gone
    assert np.abs(B @ (T - T_true)).max() < 0.02 * np.abs(B @ (T_true - arm3.ambient_C)).max()


# --------------------------------------------------------------------------- metrics
def test_arm_metrics_zero_on_the_reference_and_millimetres(arm3: ArmModel) -> None:
    arm = arm3.params
    ref = make_arm_reference("circle", arm, period_s=20.0)
    res = run_closed_loop(ArmPid(arm), ArmPlant(arm3), ref, 1.0,
                          guard=ArmThermalGuard(arm, 0.1))
    res.x[:, :6] = res.reference  # as if it tracked perfectly
    m = arm_metrics(res, arm3)
    assert m.tip_rmse_mm < 1e-9 and m.modules[0].theta_rmse < 1e-12
    # a 1° shift of module 1's bend moves the tip by about (3 h) * 1° in the top view
    res.x[:, 0] += math.radians(1.0)
    m = arm_metrics(res, arm3)
    h = arm.modules[0].wrist.geometry.plate_distance_m
    assert 1.5 * h * math.radians(1) * 1e3 < m.tip_rmse_mm < 3.5 * h * math.radians(1) * 1e3
    assert m.modules[0].theta_rmse == pytest.approx(math.radians(1.0))
    d = m.to_dict()
    assert {"tip_rmse_mm", "tip_me_mm", "modules"} <= set(d)
    assert "theta_rmse_deg" in d["modules"][0]
    _ = kin  # kinematics imported for the reader: tilt/pose conventions as the wrist


def test_the_report_formatter_is_pure_markdown() -> None:
    from tcawrist.experiments.arm import ArmReport, ArmReportRow, format_arm_report

    row = ArmReportRow("twin", "square", "nmpc", 0.27, 1.12, (0.06, 0.08, 0.09), 71.0, 1.5,
                       9.0, 0)
    text = format_arm_report(ArmReport((row, row), "arm3", 20.0, False))
    assert "**Plant: twin**" in text and text.count("| square | nmpc | 0.27 |") == 2
    assert "0.06, 0.08, 0.09" in text


# --------------------------------------------------------------------------- IK vs heating
def _corner_pose(arm3: ArmModel) -> tuple[np.ndarray, object]:
    from tcawrist.control.arm_references import holding_pose

    ref = make_arm_reference("square", arm3.params)
    xy = ref.path.vertices()[1]  # the first corner, 56.6 mm from the axis
    th, ph = ref.ik.solve(xy)
    tx, ty = kin.tilt_from_pose(th, ph)
    return xy, holding_pose(arm3, np.stack([tx, ty], axis=-1).ravel(), xy)


def test_equal_bends_are_within_a_kelvin_of_the_least_hottest_pose(arm3: ArmModel) -> None:
    from tcawrist.control.arm_references import least_heating_pose

    xy, equal = _corner_pose(arm3)
    assert equal.tip_error_m < 1e-12 and len(set(equal.theta_deg)) == 1
    best = least_heating_pose(arm3, xy, "hottest")
    assert best.converged and best.tip_error_m < 1e-6
    assert best.hottest_C <= equal.hottest_C + 1e-6
    assert equal.hottest_C - best.hottest_C < 1.0  # equal bends: near the coolest choice
    assert np.ptp(best.theta_deg) < 2.0  # and near-equal bends are that choice
    with pytest.raises(ValueError, match="objective"):
        least_heating_pose(arm3, xy, "cheapest")


@pytest.mark.slow
def test_least_power_bends_the_mount_module_and_heats_it(arm3: ArmModel) -> None:
    from tcawrist.control.arm_references import least_heating_pose

    xy, equal = _corner_pose(arm3)
    cheap = least_heating_pose(arm3, xy, "power")
    assert cheap.tip_error_m < 1e-4
    assert cheap.power_W < 0.95 * equal.power_W
    th = cheap.theta_deg
    assert th[0] > th[1] > th[2] and th[0] > 1.3 * equal.theta_deg[0]
    assert cheap.hottest_C > equal.hottest_C + 10.0
