"""The multi-segment arm: parameters, chain kinematics, coupled dynamics, statics, coupling."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tcawrist import params
from tcawrist.arm_params import (
    ArmParams,
    Mounting,
    ParameterError,
    arm_presets,
    load_arm,
    loads_arm,
    uniform_arm,
)
from tcawrist.model import WristModel
from tcawrist.model.arm import ArmIntegrator, ArmModel
from tcawrist.model.arm_decoupled import DecoupledArm, coupling_effect, lumped_loads
from tcawrist.model.arm_lagrangian import build_arm, symbolic_arm_constants
from tcawrist.model.wrist import polar_to_tilt_state
from tcawrist.sim.integrators import IntervalIntegrator

ARM3 = (Path(params.__file__).parent / "presets" / "arm3.toml").read_text()


@pytest.fixture(scope="module")
def arm3() -> ArmParams:
    return load_arm("arm3")


@pytest.fixture(scope="module")
def model3(arm3: ArmParams) -> ArmModel:
    return ArmModel(arm3)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- parameters
def test_arm3_preset_is_the_papers_arm(arm3: ArmParams) -> None:
    assert "arm3" in arm_presets()
    assert "arm3" not in params.presets()  # not offered as a wrist preset
    assert arm3.n_modules == 3
    assert arm3.counts == (3, 2, 1)  # base to tip (docs/arm.md: the torque check)
    assert arm3.total_mass_kg == pytest.approx(0.220, abs=1e-6)  # the paper's 220 g
    assert arm3.mounting is Mounting.HANGING  # the paper's "top" module is at the mount
    assert arm3.gravity_vector == (0.0, 0.0, 9.8)
    up = load_arm("arm3_upright")
    assert up.mounting is Mounting.UPRIGHT and up.gravity_vector == (0.0, 0.0, -9.8)
    assert up.modules == arm3.modules
    mini = params.load("mini")
    assert arm3.straight_length_m == pytest.approx(3 * mini.geometry.plate_distance_m)
    # three TCAs per side: 3 k and R/3 on the same supply
    w = arm3.modules[0].wrist
    assert w.effective_tca()["k"][0] == pytest.approx(3 * mini.tca.stiffness_N_per_m)
    assert w.max_power_W == pytest.approx(3 * mini.max_power_W)


def test_module_from_file_relative_to_the_arm_file(tmp_path: Path) -> None:
    (tmp_path / "mod.toml").write_text(params.to_toml(params.load("mini")))
    text = ARM3.replace('preset = "mini"\ncount_per_side = 2', 'file = "mod.toml"\n'
                        'count_per_side = 2')
    (tmp_path / "a.toml").write_text(text)
    a = load_arm(tmp_path / "a.toml")
    assert a.modules[1].source == str(tmp_path / "mod.toml")
    assert a.modules[1].wrist.tca.count_per_side == 2
    assert a.counts == (3, 2, 1)


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("count_per_side = 2", "count_per_side = 0", "module[2].count_per_side"),
        ("count_per_side = 2", "count_per_side = 2.5", "module[2].count_per_side"),
        ("count_per_side = 1", "count_per_sid = 1", "module[3].count_per_sid"),
        ('preset = "mini"\ncount_per_side = 3', 'preset = "maxi"\ncount_per_side = 3',
         "module[1].preset"),
        ('preset = "mini"\ncount_per_side = 3', 'preset = "mini"\nfile = "x.toml"\n'
         'count_per_side = 3', "module[1].preset"),
        ('preset = "mini"\ncount_per_side = 3', 'file = "nowhere.toml"\ncount_per_side = 3',
         "module[1].file"),
        ("tca_mass_g = 0.15\n\n[[module]]\npreset", "tca_mass_g = -1\n\n[[module]]\npreset",
         "module[1].tca_mass_g"),
        ("mass_g = 0.0", "mass_g = -5.0", "payload.mass_g"),
        ("offset_mm = 0.0", "offset_mm = 'high'", "payload.offset_mm"),
        ("offset_mm = 0.0", "offset_mm = 0.0\nheight_mm = 3", "payload.height_mm"),
        ('mounting = "hanging"', 'mounting = "sideways"', "mounting"),
        ('mounting = "hanging"', 'mounting = "hanging"\nmodules = 3', "modules"),
    ],
)
def test_parameter_errors_name_the_key(old: str, new: str, key: str) -> None:
    assert old in ARM3
    with pytest.raises(ParameterError) as exc:
        loads_arm(ARM3.replace(old, new, 1))
    assert str(exc.value).startswith(key + ":"), str(exc.value)


def test_no_modules_and_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match=r"^module: need at least one"):
        loads_arm('name = "x"\n')
    with pytest.raises(ParameterError, match="no such arm file or preset"):
        load_arm("arm99")
    bad = tmp_path / "bad.toml"
    bad.write_text(ARM3.replace("count_per_side = 2", "count_per_side = 9"))
    with pytest.raises(ParameterError, match=r"bad\.toml: module\[2\]\.count_per_side"):
        load_arm(bad)
    with pytest.raises(ParameterError, match=r"^module: need 1 to"):
        uniform_arm(0)
    with pytest.raises(ParameterError, match=r"^count_per_side: need 3"):
        load_arm().with_counts((1, 2))


# --------------------------------------------------------------------------- kinematics
def test_straight_arm_kinematics(model3: ArmModel) -> None:
    R, P = model3.plate_frames(np.zeros(6))
    h = model3.params.modules[0].wrist.geometry.plate_distance_m
    assert np.allclose(P, [[0, 0, h], [0, 0, 2 * h], [0, 0, 3 * h]], atol=1e-15)
    assert np.allclose(R, np.eye(3), atol=1e-15)
    assert np.allclose(model3.lengths(np.zeros(6)), h, atol=1e-15)


@pytest.mark.parametrize("phi_deg", [0.0, 90.0, 222.0])
def test_bent_poses_tip_by_hand(model3: ArmModel, phi_deg: float) -> None:
    h = model3.params.modules[0].wrist.geometry.plate_distance_m
    ph = math.radians(phi_deg)
    Rz = _rot_z(ph)
    # (a) module 1 bent by 30°, the others straight: tip = p1 + 2h along the plate axis
    th = math.radians(30)
    q = model3.rest_state([th, 0, 0], [ph, 0, 0])[:6]
    p1 = h * np.array([math.sin(th / 2) * math.cos(ph), math.sin(th / 2) * math.sin(ph),
                       math.cos(th / 2)])
    axis = np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])
    assert np.allclose(model3.tip_position(q), p1 + 2 * h * axis, atol=1e-14)
    # (b) a planar arc, 20° per module: plate k at h sum_j (sin, cos)((j - 1/2) 20°)
    th = math.radians(20)
    q = model3.rest_state([th] * 3, [ph] * 3)[:6]
    _, P = model3.plate_frames(q)
    for k in range(3):
        a = np.array([(j + 0.5) * th for j in range(k + 1)])
        planar = h * np.array([np.sin(a).sum(), 0.0, np.cos(a).sum()])
        assert np.allclose(P[k], Rz @ planar, atol=1e-14)
    # (c) an S: +25° then -25° in the same plane: the top plate is parallel to the base
    th = math.radians(25)
    q = model3.rest_state([th, th, 0], [ph, ph + math.pi, 0])[:6]
    R, P = model3.plate_frames(q)
    assert np.allclose(R[1], np.eye(3), atol=1e-14)
    s_shape = h * np.array([math.sin(th / 2) + math.sin(th / 2), 0.0,
                            math.cos(th / 2) + math.cos(th / 2) + 1.0])
    assert np.allclose(P[2], Rz @ s_shape, atol=1e-14)


def test_frames_are_rotations_and_each_module_keeps_its_wrist_pose(model3: ArmModel) -> None:
    rng = np.random.default_rng(3)
    th = np.radians(rng.uniform(0, 40, 3))
    ph = rng.uniform(0, 2 * math.pi, 3)
    q = model3.rest_state(th, ph)[:6]
    R, P = model3.plate_frames(q)
    base_R, base_p = np.eye(3), np.zeros(3)
    for i in range(3):
        assert np.allclose(R[i].T @ R[i], np.eye(3), atol=1e-14)
        assert np.linalg.det(R[i]) == pytest.approx(1.0, abs=1e-14)
        rel = base_R.T @ R[i]  # module i's own bend
        assert math.acos(np.clip(rel[2, 2], -1, 1)) == pytest.approx(th[i], abs=1e-12)
        h = model3.params.modules[i].wrist.geometry.plate_distance_m
        assert np.linalg.norm(P[i] - base_p) == pytest.approx(h, rel=1e-14)
        base_R, base_p = R[i], P[i]
    assert np.allclose(model3.module_poses(q), np.stack([th, ph], axis=1), atol=1e-12)


# --------------------------------------------------------------------------- one module
@pytest.mark.parametrize("preset", ["mini", "twin"])
def test_one_module_arm_equals_the_wrist(preset: str) -> None:
    """Same ODE, energy, mass matrix and RK4/CVODES trajectories as WristModel."""
    w = params.load(preset).replace(mass={"payload_kg": 0.03, "payload_offset_m": 0.01})
    wm = WristModel(w)
    a1 = uniform_arm(1, w.replace(mass={"payload_kg": 0.0, "payload_offset_m": 0.0}),
                     payload_kg=0.03, payload_offset_m=0.01)
    am = ArmModel(a1)
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = wm.rest_state(rng.uniform(0, 0.8), rng.uniform(0, 2 * math.pi))
        x[2:4] = rng.normal(0, 0.5, 2)
        x[4:] = rng.uniform(25, 120, 3)
        u = rng.uniform(0, 3, 3)
        xt = polar_to_tilt_state(x)
        assert np.allclose(am.dynamics(xt, u), wm.dynamics_internal(xt, u), rtol=1e-11,
                           atol=1e-10)
        assert am.energy(xt) == pytest.approx(wm.energy(x), rel=1e-12)
        assert np.allclose(am.mass_matrix(xt[:2]), wm.mass_matrix_tilt(*xt[:2]), rtol=1e-12,
                           atol=1e-15)
        assert np.allclose(am.tensions(xt), wm.tensions(x), rtol=1e-12)
    U = np.tile([2.5, 0.4, 1.0], (50, 1))
    U[25:] = [0.0, 3.0, 0.5]
    x0 = polar_to_tilt_state(wm.rest_state(0.2, 1.0))
    Xw = IntervalIntegrator(wm, 0.1, "rk4").run(x0, U)
    Xa = ArmIntegrator(am, 0.1, "rk4", substeps=20).run(x0, U)  # the wrist's default
    assert np.abs(Xa - Xw).max() < 1e-12  # same steps, same model: rounding only
    assert np.ptp(Xw[:, 0]) > 0.05  # it moved
    # CVODES: BDF (wrist) against Adams (arm), both at rtol 1e-11
    Xw = IntervalIntegrator(wm, 0.1, "adaptive", rtol=1e-11, atol=1e-12).run(x0, U)
    Xa = ArmIntegrator(am, 0.1, "adaptive", rtol=1e-11, atol=1e-12).run(x0, U)
    assert np.abs(Xa[:, :2] - Xw[:, :2]).max() < 1e-9  # tilt
    assert np.abs(Xa[:, 2:4] - Xw[:, 2:4]).max() < 1e-7  # tilt rate (1/s)
    assert np.abs(Xa[:, 4:] - Xw[:, 4:]).max() < 1e-7  # °C (twin friction: 2e-8)


# --------------------------------------------------------------------------- dynamics
def test_formulations_agree_and_mass_matrix_is_spd() -> None:
    """Projected Newton-Euler and Euler-Lagrange: the same equations (CasADi VM, N = 2)."""
    ks, glob, p = symbolic_arm_constants(2)
    a, b = build_arm(ks, glob, "rod", "projected"), build_arm(ks, glob, "rod", "lagrange")
    fa = ca.Function("a", [a.x, a.u, p], [a.xdot, a.mass])
    fb = ca.Function("b", [b.x, b.u, p], [b.xdot, b.mass])
    arm = uniform_arm(2, counts=(2, 1), payload_kg=0.02, payload_offset_m=0.01,
                      base_mass_kg=0.018, mounted_mass_kg=0.01, tca_mass_kg=0.0002)
    m = ArmModel(arm)
    rng = np.random.default_rng(5)
    for _ in range(10):
        x = m.rest_state(rng.uniform(0, 0.7, 2), rng.uniform(0, 2 * math.pi, 2))
        x[4:8] = rng.normal(0, 0.3, 4)
        x[8:] = rng.uniform(25, 100, 6)
        u = rng.uniform(0, 3, 6)
        xa, Ma = (np.asarray(v) for v in fa(x, u, m.p))
        xb, Mb = (np.asarray(v) for v in fb(x, u, m.p))
        assert np.allclose(xa, xb, rtol=1e-9, atol=1e-9)
        assert np.allclose(Ma, Mb, rtol=1e-12, atol=1e-16)
        assert np.allclose(Ma, Ma.T, atol=1e-16)
        assert np.linalg.eigvalsh(Ma).min() > 0
        assert np.allclose(m.dynamics(x, u), xa.ravel(), rtol=1e-12, atol=1e-12)


def test_kinetic_energy_of_the_chain_from_finite_differences_of_the_frames() -> None:
    """Independent of the symbolic chain: plates' velocities and body rates from d(frames)/dt."""
    w = params.load("mini").replace(mass={"link_mass_kg": 1e-12,
                                          "link_inertia_kg_m2": (1e-15, 1e-15, 1e-15)})
    arm = uniform_arm(3, w, counts=(3, 2, 1), base_mass_kg=0.02, mounted_mass_kg=0.01)
    m = ArmModel(arm)
    r, M = w.geometry.plate_radius_m, w.mass.plate_mass_kg
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = m.rest_state(np.radians(rng.uniform(0, 35, 3)), rng.uniform(0, 2 * math.pi, 3))[:6]
        dq = rng.normal(0, 0.5, 6)
        eps = 1e-6
        (Rp, Pp), (Rm, Pm) = m.plate_frames(q + eps * dq), m.plate_frames(q - eps * dq)
        R, _ = m.plate_frames(q)
        E = 0.0
        for i in range(3):
            v = (Pp[i] - Pm[i]) / (2 * eps)
            W = R[i].T @ (Rp[i] - Rm[i]) / (2 * eps)  # skew body rate
            om = np.array([W[2, 1], W[0, 2], W[1, 0]])
            disc = M + (0.02 if i < 2 else 0.0)  # the next module's base rides on plate i
            E += 0.5 * (disc + 0.01) * v @ v
            E += 0.5 * disc * r * r * (om[0] ** 2 + om[1] ** 2 + 2 * om[2] ** 2) / 4
        assert 0.5 * dq @ m.mass_matrix(q) @ dq == pytest.approx(E, rel=1e-7)


#: measured drift over 3 s (Adams, rtol 1e-11): ~1e-10 J, against ~5e-3 J exchanged
ENERGY_DRIFT_J = 1e-8


@pytest.mark.slow
def test_energy_conserved_without_damping_or_input(arm3: ArmParams) -> None:
    mods = [m.__class__(m.wrist.replace(tca={"damping_N_s_per_m": 0.0}), m.source,
                        m.base_mass_kg, m.mounted_mass_kg, m.tca_mass_kg)
            for m in arm3.modules]
    m = ArmModel(arm3.with_modules(mods).with_payload(0.02, 0.01))
    x0 = m.rest_state(np.radians([8, 12, 15]), np.radians([40, 200, 300]))
    x0[6:12] = [0.2, -0.3, 0.5, 0.1, -0.4, 0.6]
    X = ArmIntegrator(m, 0.1, "adaptive", rtol=1e-11, atol=1e-13).run(x0, np.zeros((30, 9)))
    E = np.array([m.energy(x) for x in X])
    assert np.max(np.abs(E - m.energy(x0))) < ENERGY_DRIFT_J
    kinetic = np.array([m._aux(x)[1].item() for x in X])
    assert kinetic.max() > 1e-3  # energy really moves between kinetic and potential
    # with the TCAs' damping, energy only decreases
    md = ArmModel(arm3)
    Xd = ArmIntegrator(md, 0.1, "rk4").run(x0, np.zeros((30, 9)))
    Ed = np.array([md.energy(x) for x in Xd])
    assert np.all(np.diff(Ed) < 1e-12)
    assert Ed[-1] < md.energy(x0) - 1e-3


@pytest.mark.parametrize("mounting", ["upright", "hanging"])
def test_rotated_input_gives_rotated_pose(arm3: ArmParams, mounting: str) -> None:
    """TCA j+1 heated as TCA j was: every module's phi + 120°, the tip rotated by 120°."""
    m = ArmModel(arm3.with_mounting(mounting).with_payload(0.03, 0.02))
    T = m.ambient_C + np.array([60, 10, 0, 0, 45, 20, 5, 0, 70.0])
    Trot = np.concatenate([np.roll(T[3 * i:3 * i + 3], 1) for i in range(3)])
    q, qr = m.static_equilibrium(T), m.static_equilibrium(Trot)
    pa, pb = m.module_poses(q), m.module_poses(qr)
    assert np.allclose(pa[:, 0], pb[:, 0], atol=1e-10)
    assert np.allclose(np.mod(pb[:, 1] - pa[:, 1], 2 * math.pi), 2 * math.pi / 3, atol=1e-9)
    R120 = _rot_z(2 * math.pi / 3)
    assert np.allclose(m.tip_position(qr), R120 @ m.tip_position(q), atol=1e-13)
    # and in time: a rotated power sequence gives the rotated trajectory
    U = np.tile([2.0, 0.0, 0.5, 0.0, 3.0, 1.0, 1.5, 0.0, 2.5], (30, 1))
    Ur = np.concatenate([np.roll(U[:, 3 * i:3 * i + 3], 1, axis=1) for i in range(3)], axis=1)
    integ = ArmIntegrator(m, 0.1, "rk4")
    X, Xr = integ.run(m.rest_state(), U), integ.run(m.rest_state(), Ur)
    tips = np.array([m.tip_position(x) for x in X])
    tips_r = np.array([m.tip_position(x) for x in Xr])
    assert np.allclose(tips_r, tips @ R120.T, atol=1e-12)
    assert np.ptp(tips[:, 0]) > 3e-4  # m: it moved


# --------------------------------------------------------------------------- statics
def test_static_equilibrium_is_consistent(model3: ArmModel) -> None:
    T = model3.ambient_C + np.array([50, 0, 0, 0, 30, 0, 10, 0, 40.0])
    q = model3.static_equilibrium(T)
    x = np.concatenate([q, np.zeros(6), T])
    assert np.abs(model3.dynamics(x, np.zeros(9))[6:12]).max() < 1e-8  # at rest, no accel
    # the least heating that holds q is the heating that produced it (common mode removed)
    Th = model3.holding_temperatures(q)
    dT, dTh = (T - model3.ambient_C).reshape(3, 3), (Th - model3.ambient_C).reshape(3, 3)
    assert np.allclose(dTh, dT - dT.min(axis=1, keepdims=True), atol=1e-8)
    assert np.allclose(model3.static_equilibrium(Th), q, atol=1e-11)
    # constant powers: the arm settles at the statics of the steady temperatures (the
    # slowest mechanical mode decays as exp(-0.9 t): 25 s take the start's 0.1 to 1e-10)
    lam = np.concatenate([m.wrist.effective_tca()["lam"] for m in model3.params.modules])
    P = (T - model3.ambient_C) * lam
    X = ArmIntegrator(model3, 0.1, "rk4").run(np.concatenate([np.zeros(12), T]),
                                              np.tile(P, (250, 1)))
    assert np.allclose(X[-1, :6], q, atol=1e-9)
    assert np.allclose(X[-1, 12:], T, atol=1e-9)


def test_gravity_sags_the_upright_arm_and_straightens_the_hanging_one(arm3: ArmParams) -> None:
    """Module 1 bent by heat: gravity bends the upper modules on (upright) or back (hanging)."""
    T = np.full(9, 25.0)
    T[0] += 60
    mu = ArmModel(arm3.with_mounting("upright"))
    up = mu.module_poses(mu.static_equilibrium(T))
    mh = ArmModel(arm3.with_mounting("hanging"))
    hang = mh.module_poses(mh.static_equilibrium(T))
    assert math.degrees(up[0, 0]) > math.degrees(hang[0, 0]) + 1.0  # load helps / resists
    for i in (1, 2):  # upper modules: toward TCA 1 (90°) upright, away (270°) hanging
        assert math.degrees(up[i, 0]) > 0.1 and math.degrees(hang[i, 0]) > 0.1
        assert math.degrees(up[i, 1]) == pytest.approx(90.0, abs=1e-6)
        assert math.degrees(hang[i, 1]) == pytest.approx(270.0, abs=1e-6)


def test_one_module_statics_match_the_wrist_steady_state() -> None:
    w = params.load("mini")
    am = ArmModel(uniform_arm(1, w, payload_kg=0.05, payload_offset_m=0.02))
    wm = WristModel(w.replace(mass={"payload_kg": 0.05, "payload_offset_m": 0.02}))
    T = np.array([85.0, 25.0, 40.0])
    q = am.static_equilibrium(T)
    x = np.concatenate([q, [0.0, 0.0], T])
    assert np.abs(wm.dynamics_internal(x, np.zeros(3))[2:4]).max() < 1e-8


def test_hierarchical_counts_balance_the_holding_heat(arm3: ArmParams) -> None:
    """docs/arm.md: hanging, at a uniform 20° bend, 3/2/1 from the mount needs about the same
    heat in every module; one TCA per side at the mount needs 13 K more there."""
    m = ArmModel(arm3)
    q = m.rest_state(np.radians([20] * 3), np.radians([90] * 3))[:6]
    hier = m.holding_temperatures(q).reshape(3, 3).max(axis=1) - 25
    lit = ArmModel(arm3.with_counts((1, 2, 3))).holding_temperatures(q).reshape(3, 3).max(
        axis=1) - 25
    assert np.ptp(hier) < 0.1 * hier.mean()  # measured 61.2, 60.4, 57.8 K
    assert lit[0] > hier[0] + 10.0  # measured 74.1 K
    tau = m.gravity_torques(q)
    assert tau[0] > tau[1] > tau[2] > 0  # the module at the mount holds the most
    assert tau[0] == pytest.approx(0.0642, abs=5e-4)  # N m, docs/arm.md


# --------------------------------------------------------------------------- integrators
def test_rk4_matches_cvodes_on_the_arm(model3: ArmModel) -> None:
    U = np.tile([2.0, 0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 1.0], (20, 1))
    x0 = model3.rest_state(np.radians([5, 5, 5]), np.radians([0, 120, 240]))
    Xr = ArmIntegrator(model3, 0.1, "rk4").run(x0, U)
    Xa = ArmIntegrator(model3, 0.1, "adaptive").run(x0, U)
    # released from a bent pose: the fast modes ring; RK4 at 2.5 ms: measured 6e-6
    assert np.abs(Xr[:, :6] - Xa[:, :6]).max() < 2e-5  # tilt
    assert np.abs(Xr[:, 12:] - Xa[:, 12:]).max() < 1e-9  # °C
    x0 = model3.rest_state()  # heated from rest: smooth, measured 1e-8
    Xr = ArmIntegrator(model3, 0.1, "rk4").run(x0, U)
    Xa = ArmIntegrator(model3, 0.1, "adaptive").run(x0, U)
    assert np.abs(Xr[:, :6] - Xa[:, :6]).max() < 1e-7
    with pytest.raises(ValueError, match="9 columns"):
        ArmIntegrator(model3).run(x0, np.zeros((2, 3)))


def test_a_failed_arm_integration_is_the_wrists_integration_error(model3: ArmModel) -> None:
    from tcawrist.sim.integrators import IntegrationError as WristIntegrationError

    x0 = model3.rest_state()
    x0[0] = np.nan  # a NaN state: RK4 carries it to the end, the check names the period
    with pytest.raises(WristIntegrationError, match="NaN/inf in period 0"):
        ArmIntegrator(model3, 0.1, "rk4").run(x0, np.zeros((2, model3.n_u)))


def test_any_number_of_modules(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TCAWRIST_COMPILE", "0")  # a layout only this test builds: not compiled
    m = ArmModel(uniform_arm(2, counts=(2, 1), payload_kg=0.01))
    x = m.rest_state()
    assert m.n_x == 14 and m.n_u == 6
    assert np.abs(m.dynamics(x, np.zeros(6))).max() < 1e-9  # straight rest: equilibrium
    assert m.tip_position(x[:4])[2] == pytest.approx(
        2 * params.load("mini").geometry.plate_distance_m)


# --------------------------------------------------------------------------- decoupling
def test_decoupled_model_is_exact_for_one_module_and_wrong_for_three(arm3: ArmParams) -> None:
    one = uniform_arm(1, payload_kg=0.02, payload_offset_m=0.01)
    d1, c1 = DecoupledArm(one), ArmModel(one)
    T = np.array([80.0, 30.0, 25.0])
    assert np.allclose(d1.static_equilibrium(T), c1.static_equilibrium(T), atol=1e-12)
    # the lumped loads: everything above, tip module carries the payload only
    loads = lumped_loads(arm3)
    top = arm3.modules[2].total_mass_kg
    assert loads[1][0] == pytest.approx(top, rel=1e-12)
    assert loads[0][0] == pytest.approx(top + arm3.modules[1].total_mass_kg, rel=1e-12)
    assert loads[2] == (0.0, 0.0)
    r = coupling_effect(arm3, duration_s=30.0, heat_K=(60.0,))
    # the coupling matters at the millimetre level: measured ~5 mm static, ~3 mm dynamic
    assert 1.0 < r.static["tip_max_mm"] < 20.0
    assert 0.3 < r.dynamic["tip_rmse_mm"] < 20.0
    assert max(r.static["theta_max_deg"]) > 0.3


def test_lumped_links_are_a_small_error(arm3: ArmParams, monkeypatch: pytest.MonkeyPatch
                                        ) -> None:
    rod = ArmModel(arm3)
    monkeypatch.setenv("TCAWRIST_COMPILE", "0")  # a layout only this test builds: not compiled
    lumped = ArmModel(arm3, links="lumped")
    T = 25 + np.array([60, 0, 0, 0, 40, 0, 0, 0, 60.0])
    qa, qb = rod.static_equilibrium(T), lumped.static_equilibrium(T)
    d = 1e3 * np.linalg.norm(rod.tip_position(qa) - rod.tip_position(qb))
    assert 1e-3 < d < 2.0  # mm: measured in docs/arm.md
    q = rod.rest_state(np.radians([15, 15, 15]), np.radians([0, 0, 0]))[:6]
    Ma, Mb = rod.mass_matrix(q), lumped.mass_matrix(q)
    assert 0 < np.linalg.norm(Ma - Mb) / np.linalg.norm(Ma) < 0.5


@pytest.mark.slow
def test_four_modules_build_and_hold() -> None:
    m = ArmModel(uniform_arm(4, counts=(4, 3, 2, 1)))
    T = m.ambient_C.copy()
    T[0::3] += 50
    q = m.static_equilibrium(T)
    assert np.all(np.degrees(m.module_poses(q)[:, 0]) > 5)
