"""The Gymnasium environment ``tcawrist/Arm-v0``: API, seeding, randomisation, limits."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from tcawrist.arm_params import load_arm  # noqa: E402
from tcawrist.experiments.arm import arm_twin  # noqa: E402
from tcawrist.gym import ARM_ENV_ID, ArmEnv, ArmEnvConfig  # noqa: E402
from tcawrist.gym.arm import DEFAULT_SPREAD  # noqa: E402

#: Short episodes keep the tests fast: no lead-in, 4 s of the 180 s circle.
SHORT = {"lead_in_s": 0.0, "duration_s": 4.0}
N_CH = 9  # arm3: three modules, three channels each


def rollout(env, seed: int, steps: int, action_seed: int = 0):
    """Observations, rewards, flags and infos of ``steps`` seeded random actions."""
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info["params"])]
    for _ in range(steps):
        o, r, term, trunc, inf = env.step(rng.random(N_CH).astype(np.float32))
        out.append((o, r, term, trunc, inf))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("temperatures", [False, True])
def test_check_env_passes_without_warnings(temperatures):
    made = gym.make(ARM_ENV_ID, observe_temperatures=temperatures, **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(made.unwrapped)
    # 6 module components, measured tip, reference tip now + 4 previews, 9 inputs (+ 9 T)
    assert made.unwrapped.observation_space.shape == ((6 + 2 + 10 + 9 + 9,) if temperatures
                                                      else (6 + 2 + 10 + 9,))
    assert made.unwrapped.action_space.shape == (N_CH,)


def test_observation_layout_and_action_scaling():
    env = ArmEnv(randomize=False, safety_guard=False, observe_temperatures=True, **SHORT)
    names = env.observation_names
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs in env.observation_space
    # the reference tip now: the circle's start point, 50 mm along +x
    i = names.index("ref_tip_x_mm")
    assert obs[i] == pytest.approx(50.0, rel=1e-6) and obs[i + 1] == pytest.approx(0, abs=1e-5)
    # the 5 s preview is 10 degrees further round the 180 s circle
    j = names.index("ref_tip_x_5s_mm")
    assert math.atan2(obs[j + 1], obs[j]) == pytest.approx(math.radians(10), rel=1e-5)
    # the arm starts settled near straight: measured tip within a few mm of the axis
    k = names.index("meas_tip_x_mm")
    assert math.hypot(obs[k], obs[k + 1]) < 5.0
    assert np.allclose(obs[names.index("T1_est"):], 0.0)  # estimates start at ambient
    p_max = np.asarray(info["plant"]["max_power_W"])
    assert p_max.shape == (N_CH,) and p_max[0] > p_max[8]  # 3 TCAs per side vs 1
    a = np.linspace(0.0, 1.0, N_CH).astype(np.float32)
    obs, _, _, _, inf = env.step(a)
    assert np.allclose(inf["applied_W"], a * p_max)
    u = names.index("u1_prev")
    assert np.allclose(obs[u:u + N_CH], a, atol=1e-6)
    _, _, _, _, inf = env.step(np.array([2.0, -1.0, np.nan] + [0.0] * 6))
    assert np.allclose(inf["applied_W"], [p_max[0]] + [0.0] * 8)


def test_bending_one_side_moves_the_measured_tip():
    env = ArmEnv(randomize=False, safety_guard=False, lead_in_s=0.0, duration_s=30.0)
    names = env.observation_names
    obs0, _ = env.reset(seed=0)
    a = np.zeros(N_CH, np.float32)
    a[0::3] = 0.6  # TCA 1 of every module
    for _ in range(150):
        obs, *_ = env.step(a)
    k = names.index("meas_tip_x_mm")
    moved = math.hypot(obs[k] - obs0[k], obs[k + 1] - obs0[k + 1])
    assert moved > 10.0  # mm
    # every module bends (its own top-view point leaves the origin)
    for i in range(3):
        assert math.hypot(obs[2 * i], obs[2 * i + 1]) > math.radians(2.0)


def test_same_seed_same_episode_other_seed_other_plant():
    env_a, env_b = ArmEnv(**SHORT), ArmEnv(**SHORT)
    a, b = rollout(env_a, 42, 40), rollout(env_b, 42, 40)
    assert len(a) == len(b) == 41
    assert a[0][4] == b[0][4]  # the draw
    for (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) in zip(a[1:], b[1:], strict=True):
        assert np.array_equal(oa, ob) and ra == rb and ta == tb and ua == ub
        assert ia["tip_error_mm"] == ib["tip_error_mm"]
    c = rollout(env_a, 43, 40)
    assert c[0][4]["rel.k.m1"] != a[0][4]["rel.k.m1"]
    assert not np.array_equal(c[10][0], a[10][0])


def test_randomisation_within_the_spread_and_in_info():
    env = ArmEnv(payload_g=(5.0, 15.0), **SHORT)
    twin = arm_twin(load_arm("arm3"))
    k0 = [m.wrist.effective_tca()["k"] for m in twin.modules]
    lam0 = [m.wrist.effective_tca()["lam"] for m in twin.modules]
    seen = set()
    env.reset(seed=5)
    for _ in range(10):
        _, info = env.reset()
        p, plant = info["params"], info["plant"]
        for name, s in DEFAULT_SPREAD.items():
            for i in range(1, 4):
                assert -s <= p[f"rel.{name}.m{i}"] <= s
        for i in range(3):
            # the plant in the environment is the one of the drawn errors: all three
            # TCAs of module i scaled by the module's one factor
            assert plant["k_N_per_m"][i] == pytest.approx(
                [k * (1 + p[f"rel.k.m{i + 1}"]) for k in k0[i]], rel=1e-12)
            assert plant["lambda_W_per_K"][i] == pytest.approx(
                [v * (1 + p[f"rel.lambda.m{i + 1}"]) for v in lam0[i]], rel=1e-12)
            assert env.plant.model.params.modules[i].wrist.effective_tca()["k"] == \
                pytest.approx(plant["k_N_per_m"][i])
        assert 0.005 <= p["payload_kg"] <= 0.015
        assert plant["payload_kg"] == pytest.approx(twin.payload_kg + p["payload_kg"])
        assert env.plant.model.params.payload_kg == pytest.approx(plant["payload_kg"])
        assert 0.0 <= p["imu_noise_deg"] <= 0.2
        assert env.plant.sensors[0].model.noise_deg == pytest.approx(p["imu_noise_deg"])
        seen.add(round(p["rel.k.m1"], 12))
    assert len(seen) == 10
    # a zero spread leaves that parameter alone; a wider one is used as given
    env0 = ArmEnv(spread={"k": 0.2}, **SHORT)
    env0.reset(seed=1)
    ks = []
    for _ in range(5):
        _, info = env0.reset()
        assert all(info["params"][f"rel.c.m{i}"] == 0.0 for i in range(1, 4))
        ks += [info["params"][f"rel.k.m{i}"] for i in range(1, 4)]
    assert max(map(abs, ks)) <= 0.2 and max(map(abs, ks)) > DEFAULT_SPREAD["k"]


def test_nominal_episodes_and_replay():
    env = ArmEnv(randomize=False, **SHORT)
    _, i1 = env.reset(seed=1)
    _, i2 = env.reset(seed=2)
    assert not any(k.startswith("rel.") for k in i1["params"])
    assert i1["plant"] == i2["plant"]
    renv = ArmEnv(**SHORT)
    _, info = renv.reset(seed=9)
    _, again = renv.reset(options={"params": info["params"]})
    assert again["plant"] == info["plant"] and again["params"] == info["params"]
    with pytest.raises(ValueError, match="unknown option"):
        renv.reset(options={"bogus": 1})


def test_full_power_without_the_guard_terminates_at_t_max():
    env = ArmEnv(randomize=False, safety_guard=False, lead_in_s=0.0)
    _, info = env.reset(seed=0)
    t_max = np.asarray(info["plant"]["max_temperature_C"])
    n = info["episode_steps"]
    term = trunc = False
    k = 0
    while not (term or trunc):
        _, r, term, trunc, inf = env.step(np.ones(N_CH, np.float32))
        k += 1
    assert term and not trunc
    assert k < n
    T_true = env.plant.state[4 * 3:]  # the TRUE temperatures (polar state's last 3N)
    assert np.any(T_true > t_max) and inf["max_temperature_C"] == pytest.approx(T_true.max())
    assert r < -env.config.overheat_cost * (n - k) + 1e-9
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(N_CH))


def test_the_guard_keeps_full_power_below_t_max():
    env = ArmEnv(randomize=False, lead_in_s=0.0, duration_s=30.0)
    _, info = env.reset(seed=0)
    t_max = min(info["plant"]["max_temperature_C"])
    clipped = 0
    while True:
        _, _, term, trunc, inf = env.step(np.ones(N_CH, np.float32))
        clipped += inf["guard_clipped"]
        if term or trunc:
            break
    assert trunc and not term
    assert clipped > 0 and inf["max_temperature_C"] <= t_max


def test_truncation_at_the_references_end():
    env = ArmEnv(lead_in_s=1.0, duration_s=2.0, randomize=False)
    _, info = env.reset(seed=0)
    assert info["episode_steps"] == 30
    flags = [env.step(np.zeros(N_CH))[3] for _ in range(30)]
    assert flags[-1] and not any(flags[:-1])


def test_vectorised_env_steps():
    vec = gym.make_vec(ARM_ENV_ID, num_envs=2, vectorization_mode="sync", **SHORT)
    try:
        obs, info = vec.reset(seed=[1, 2])
        assert obs.shape == (2, 27)
        k1 = info["params"]["rel.k.m1"]  # vector infos: one array per key
        assert k1.shape == (2,) and k1[0] != k1[1]
        for _ in range(5):
            obs, rew, term, trunc, inf = vec.step(np.full((2, N_CH), 0.2, np.float32))
        assert obs.shape == (2, 27) and rew.shape == (2,) and np.all(np.isfinite(rew))
        assert not term.any() and not trunc.any()
        assert inf["tip_error_mm"].shape == (2,)
        assert not np.array_equal(obs[0], obs[1])  # two plants
    finally:
        vec.close()


def test_bad_options_are_rejected():
    with pytest.raises(TypeError, match="unknown option"):
        ArmEnv(no_such_option=1)
    with pytest.raises(ValueError, match="preview_s"):
        ArmEnv(preview_s=(0.15,))
    with pytest.raises(ValueError, match="spread"):
        ArmEnvConfig(spread={"R": 0.1})
    with pytest.raises(ValueError, match="spread"):
        ArmEnvConfig(spread={"k": 1.5})
    with pytest.raises(ValueError, match="duration_s"):
        ArmEnv(duration_s=1000.0)
    with pytest.raises(ValueError, match="unknown arm trajectory"):
        ArmEnv(trajectory="spiral")
