"""The Gymnasium environment ``tcawrist/Wrist-v0``: API, seeding, randomisation, limits."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from tcawrist import params as tp  # noqa: E402
from tcawrist.experiments.scenario import twin_of  # noqa: E402
from tcawrist.gym import ENV_ID, WristEnv, WristEnvConfig, default_spec  # noqa: E402

#: Short episodes keep the tests fast: no lead-in, 4 s of a 60 s circle.
SHORT = {"lead_in_s": 0.0, "duration_s": 4.0}


def rollout(env, seed: int, steps: int, action_seed: int = 0):
    """Observations, rewards, flags and infos of ``steps`` seeded random actions."""
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info["params"])]
    for _ in range(steps):
        o, r, term, trunc, inf = env.step(rng.random(3).astype(np.float32))
        out.append((o, r, term, trunc, inf))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("temperatures", [False, True])
def test_check_env_passes_without_warnings(temperatures):
    made = gym.make(ENV_ID, scenario=SHORT, observe_temperatures=temperatures)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(made.unwrapped)  # with a spec: the rgb_array render mode is checked too
    assert made.unwrapped.observation_space.shape == ((18,) if temperatures else (15,))


def test_spaces_and_observation_layout():
    env = WristEnv(scenario=SHORT, observe_temperatures=True)
    assert env.action_space.shape == (3,)
    assert np.all(env.action_space.low == 0) and np.all(env.action_space.high == 1)
    names = env.observation_names
    assert len(names) == env.observation_space.shape[0] == 18
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs in env.observation_space
    # the reference now: the circle's top view at t = 0, radius from the drawn grid point
    radius = math.radians(info["params"]["opt.radius_deg"])
    i = names.index("ref_x_rad")
    assert obs[i] == pytest.approx(radius, rel=1e-6) and obs[i + 1] == pytest.approx(0, abs=1e-7)
    # the 5 s preview is 30 degrees further round the 60 s circle
    j = names.index("ref_x_5s_rad")
    assert math.atan2(obs[j + 1], obs[j]) == pytest.approx(math.radians(30), rel=1e-5)
    # estimated temperatures start at ambient: feature 0
    assert np.allclose(obs[names.index("T1_est"):], 0.0)


def test_action_is_scaled_with_the_plants_power_limit():
    env = WristEnv(scenario=SHORT, randomize=False, safety_guard=False)
    _, info = env.reset(seed=0)
    p_max = np.asarray(info["plant"]["max_power_W"])
    _, _, _, _, inf = env.step(np.array([0.5, 0.0, 1.0], np.float32))
    assert np.allclose(inf["applied_W"], [0.5 * p_max[0], 0.0, p_max[2]])
    # out of range and NaN: clipped to [0, 1], NaN is no power
    _, _, _, _, inf = env.step(np.array([2.0, -1.0, np.nan]))
    assert np.allclose(inf["applied_W"], [p_max[0], 0.0, 0.0])
    obs, *_ = env.step(np.zeros(3))
    n = env._n_pose
    assert np.allclose(obs[n:n + 3], 0.0)


def test_same_seed_same_episode_other_seed_other_plant():
    env_a, env_b = WristEnv(scenario=SHORT), WristEnv(scenario=SHORT)
    a, b = rollout(env_a, 42, 40), rollout(env_b, 42, 40)
    assert len(a) == len(b) == 41
    assert a[0][4] == b[0][4]  # the drawn case
    for (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) in zip(a[1:], b[1:], strict=True):
        assert np.array_equal(oa, ob) and ra == rb and ta == tb and ua == ub
        assert ia["tracking_error_deg"] == ib["tracking_error_deg"]
    c = rollout(env_a, 43, 40)
    assert c[0][4]["rel.k.1"] != a[0][4]["rel.k.1"]
    assert not np.array_equal(c[10][0], a[10][0])


def test_randomisation_changes_the_plant_within_the_spec():
    env = WristEnv(scenario=SHORT)
    nominal = twin_of(tp.load("calibrated"))
    k0 = nominal.effective_tca()["k"]
    seen_k, seen_radius = set(), set()
    env.reset(seed=5)
    for _ in range(12):
        _, info = env.reset()
        p, plant = info["params"], info["plant"]
        assert 1.0 <= p["wind_factor"] <= 1.3
        assert 0.0 <= p["load_kg"] <= 0.05 and plant["payload_kg"] == p["load_kg"]
        assert 0.0 <= p["imu_noise_deg"] <= 0.2
        assert -0.1 <= p["rel.C_th"] <= 0.1
        assert p["opt.radius_deg"] in (10.0, 15.0, 20.0)
        for i in range(3):
            # the plant in the environment is the one of the drawn errors
            assert plant["k_N_per_m"][i] == pytest.approx(k0[i] * (1 + p[f"rel.k.{i + 1}"]),
                                                          rel=1e-12)
            assert abs(p[f"rel.k.{i + 1}"]) < 4 * 0.05  # normal, std 0.05
        assert env.plant.model.params.effective_tca()["k"] == pytest.approx(plant["k_N_per_m"])
        assert env.plant.sensor.model.noise_deg == pytest.approx(p["imu_noise_deg"])
        seen_k.add(round(plant["k_N_per_m"][0], 9))
        seen_radius.add(p["opt.radius_deg"])
    assert len(seen_k) == 12 and len(seen_radius) >= 2
    # the draw is the sweep's own: the spec's errors and distributions
    spec = default_spec()
    assert {e.name for e in spec.errors} == {"k", "c", "lambda", "C_th"}


def test_nominal_episode_is_the_specs_base():
    env = WristEnv(scenario=SHORT, randomize=False)
    _, i1 = env.reset(seed=1)
    _, i2 = env.reset(seed=2)
    assert not any(k.startswith("rel.") for k in i1["params"])
    assert i1["plant"] == i2["plant"]
    assert i1["params"]["seed"] != i2["params"]["seed"]  # the IMU noise seed is drawn


def test_reset_can_replay_given_inputs():
    env = WristEnv(scenario=SHORT)
    _, info = env.reset(seed=9)
    _, again = env.reset(options={"inputs": info["params"]})
    assert again["plant"] == info["plant"] and again["params"] == info["params"]
    with pytest.raises(ValueError, match="unknown option"):
        env.reset(options={"bogus": 1})


def test_full_power_without_the_guard_terminates_at_t_max():
    env = WristEnv(randomize=False, safety_guard=False, scenario={"lead_in_s": 0.0})
    _, info = env.reset(seed=0)
    t_max = info["plant"]["max_temperature_C"]
    n = info["episode_steps"]
    term = trunc = False
    k = 0
    while not (term or trunc):
        _, r, term, trunc, inf = env.step(np.ones(3, np.float32))
        k += 1
    assert term and not trunc
    assert k < n
    assert inf["max_temperature_C"] > t_max
    assert max(env.plant.state[4:7]) > t_max  # the TRUE temperature
    assert r < -env.config.overheat_cost * (n - k) + 1e-9
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))


def test_the_guard_keeps_full_power_below_t_max():
    env = WristEnv(randomize=False, scenario={"lead_in_s": 0.0, "duration_s": 30.0})
    _, info = env.reset(seed=0)
    t_max = info["plant"]["max_temperature_C"]
    clipped = 0
    while True:
        _, _, term, trunc, inf = env.step(np.ones(3, np.float32))
        clipped += inf["guard_clipped"]
        if term or trunc:
            break
    assert trunc and not term
    assert clipped > 0 and inf["max_temperature_C"] <= t_max


def test_truncation_at_the_references_end():
    env = WristEnv(scenario={"lead_in_s": 1.0, "duration_s": 2.0}, randomize=False)
    _, info = env.reset(seed=0)
    assert info["episode_steps"] == 30
    flags = [env.step(np.zeros(3))[3] for _ in range(30)]
    assert flags[-1] and not any(flags[:-1])


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vectorised_env_steps(mode):
    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, scenario=SHORT)
    try:
        obs, info = vec.reset(seed=[1, 2])
        assert obs.shape == (2, 15)
        k1 = info["params"]["rel.k.1"]  # vector infos: one array per key
        assert k1.shape == (2,) and k1[0] != k1[1]
        for _ in range(5):
            obs, rew, term, trunc, _ = vec.step(np.full((2, 3), 0.2, np.float32))
        assert obs.shape == (2, 15) and rew.shape == (2,) and np.all(np.isfinite(rew))
        assert not term.any() and not trunc.any()
    finally:
        vec.close()


def test_render_returns_the_live_view():
    env = WristEnv(scenario=SHORT, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.full(3, 0.5, np.float32))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 5  # not a blank frame


def test_bad_options_are_rejected():
    with pytest.raises(TypeError, match="unknown option"):
        WristEnv(no_such_option=1)
    with pytest.raises(ValueError, match="preview_s"):
        WristEnv(preview_s=(0.15,))
    with pytest.raises(ValueError, match="scenario"):
        WristEnvConfig(scenario={"payload": 1.0})


def test_the_guard_is_the_scenarios_including_its_model_error():
    """A scenario's guard_model_error reaches the environment's guard (as in a sweep)."""
    env = WristEnv(WristEnvConfig(randomize=False,
                                  scenario={"guard_model_error": 0.3, "duration_s": 1.0}))
    env.reset(seed=0)
    nominal = tp.load("calibrated").effective_tca()
    np.testing.assert_allclose(env.guard.thermal.lam, 0.7 * np.asarray(nominal["lam"]))
    np.testing.assert_allclose(env.guard.thermal.c_th, 0.7 * np.asarray(nominal["C_th"]))
