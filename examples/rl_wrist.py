# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Learning-based control on `tcawrist/Wrist-v0`
#
# The Gymnasium environment (docs/gym.md, extra `tcawrist[gym]`) steps the same simulated
# plant as every closed loop of the package, behind the same thermal guard, with a new
# perturbed twin drawn for every episode from a `tcawrist sweep` spec. This notebook needs
# nothing beyond NumPy: a scripted heuristic policy, then a linear policy learned with the
# cross-entropy method (CEM) in a minute or so. The recipe for deep RL with a well-kept
# library is at the end.
#
# `TCAWRIST_EXAMPLES_QUICK=1` shortens the episodes and the training (CI).

# %%
import os

import gymnasium as gym
import numpy as np

import tcawrist.gym  # noqa: F401  (registers tcawrist/Wrist-v0)

QUICK = os.environ.get("TCAWRIST_EXAMPLES_QUICK") == "1"
EPISODE_S = 10.0 if QUICK else 25.0

# %% [markdown]
# ## The environment
#
# Action: three heater powers as fractions of the plant's `max_power_W`. Observation: the
# IMU's pose and the reference (now and 0.5, 1, 2, 5 s ahead) as top-view points in rad,
# and the previous applied input. Reward: minus the top-view error over 10°, a small power
# cost and a heat cost near `T_max`; an episode ends early if a TCA overheats.

# %%
env = gym.make("tcawrist/Wrist-v0", scenario={"lead_in_s": 5.0, "duration_s": EPISODE_S})
base = env.unwrapped
print(base.observation_names)
obs, info = env.reset(seed=0)
print({k: round(v, 3) for k, v in info["params"].items() if k.startswith("rel.")})
print("plant conductances (W/K):", np.round(info["plant"]["lambda_W_per_K"], 4))

# %% [markdown]
# ## Two baselines and a scripted policy
#
# Heating TCA i bends the wrist towards its direction `e_i` (90°, 210°, 330°). The heuristic
# aims at the reference 5 s ahead (the TCAs' thermal lag) plus a proportional correction,
# and turns that top-view vector into powers by projecting it on the three directions.

# %%
E = np.array([[np.cos(np.radians(a)), np.sin(np.radians(a))] for a in (90, 210, 330)])
I5 = base.observation_names.index("ref_x_5s_rad")


def heuristic(obs: np.ndarray, kappa: float = 0.01, kp: float = 5.0) -> np.ndarray:
    """Powers (fractions) that bend towards the 5 s preview, with proportional feedback."""
    y, r, r5 = obs[0:2], obs[2:4], obs[I5:I5 + 2]
    s = E @ np.degrees(r5 + kp * (r - y))
    return np.clip(kappa * (s - s.min()), 0.0, 1.0).astype(np.float32)


def evaluate(policy, seeds) -> tuple[float, float]:
    """Mean return and mean top-view RMSE (degrees, after the lead-in) over seeded episodes."""
    returns, rmses = [], []
    for s in seeds:
        obs, _ = env.reset(seed=int(s))
        total, err = 0.0, []
        while True:
            obs, r, term, trunc, inf = env.step(policy(obs))
            total += r
            if inf["t_s"] > 5.0:
                err.append(inf["tracking_error_deg"])
            if term or trunc:
                break
        returns.append(total)
        rmses.append(float(np.sqrt(np.mean(np.square(err)))))
    return float(np.mean(returns)), float(np.mean(rmses))


TEST_SEEDS = [1000, 1001] if QUICK else [1000, 1001, 1002, 1003]
table = {"zero power": evaluate(lambda o: np.zeros(3, np.float32), TEST_SEEDS),
         "full power": evaluate(lambda o: np.ones(3, np.float32), TEST_SEEDS),
         "heuristic": evaluate(heuristic, TEST_SEEDS)}
for name, (ret, rmse) in table.items():
    print(f"{name:<11} return {ret:8.1f}   top-view RMSE {rmse:5.2f}°")

# %% [markdown]
# ## Learning a linear policy with the cross-entropy method
#
# The policy is linear in features per TCA — the projections of the measured pose and of
# the five reference points on the TCA's direction (in tens of degrees), its previous input
# and a bias — with weights shared by the three TCAs (the wrist's 120° symmetry): 8 numbers.
# CEM samples weight vectors from a Gaussian, keeps the best quarter by return and refits
# the Gaussian to them. Every candidate of an iteration meets the same random plants.

# %%
N_POSE = 4 + 2 * len(base.config.preview_s)


def features(obs: np.ndarray) -> np.ndarray:
    """(3 TCAs, 8 features) of an observation."""
    pts = obs[:N_POSE].reshape(-1, 2)
    proj = np.degrees(pts @ E.T).T / 10.0
    return np.column_stack([proj, obs[N_POSE:N_POSE + 3], np.ones(3)])


def linear(w: np.ndarray):
    return lambda obs: np.clip(features(obs) @ w, 0.0, 1.0).astype(np.float32)


rng = np.random.default_rng(0)
iterations, population, elite = (2, 6, 2) if QUICK else (10, 16, 4)
mean, std = np.zeros(8), np.full(8, 0.3)
for it in range(iterations):
    seeds = rng.integers(0, 10**6, size=1 if QUICK else 2)
    W = mean + std * rng.standard_normal((population, 8))
    R = np.array([evaluate(linear(w), seeds)[0] for w in W])
    best = W[np.argsort(R)[-elite:]]
    mean, std = best.mean(axis=0), best.std(axis=0) + 0.02
    print(f"iteration {it}: best return {R.max():8.1f}, median {np.median(R):8.1f}")
table["CEM linear"] = evaluate(linear(mean), TEST_SEEDS)
print("learned weights:", np.round(mean, 3))
for name, (ret, rmse) in table.items():
    print(f"{name:<11} return {ret:8.1f}   top-view RMSE {rmse:5.2f}°")

# %% [markdown]
# ## Vectorised environments
#
# `gymnasium.make_vec` runs several randomised plants side by side (`"sync"` in this
# process, `"async"` one process each); Gymnasium resets each one when its episode ends.

# %%
vec = gym.make_vec("tcawrist/Wrist-v0", num_envs=4, vectorization_mode="sync",
                   scenario={"lead_in_s": 5.0, "duration_s": EPISODE_S})
obs, info = vec.reset(seed=[0, 1, 2, 3])
print("wind factors of the 4 plants:", np.round(info["params"]["wind_factor"], 3))
for _ in range(50):
    obs, rew, term, trunc, _ = vec.step(np.stack([heuristic(o) for o in obs]))
print("rewards after 5 s:", np.round(rew, 3))
vec.close()

# %% [markdown]
# ## Deep RL: the recipe
#
# With PyTorch installed, [Stable-Baselines3](https://stable-baselines3.readthedocs.io)'s
# PPO trains an MLP policy on the same environment (not run here: CI has no PyTorch):
#
# ```python
# import gymnasium as gym
# import tcawrist.gym  # noqa: F401
# from stable_baselines3 import PPO
# from stable_baselines3.common.env_util import make_vec_env
# from stable_baselines3.common.vec_env import SubprocVecEnv, VecNormalize
#
# venv = make_vec_env("tcawrist/Wrist-v0", n_envs=8, seed=0, vec_env_cls=SubprocVecEnv,
#                     env_kwargs={"observe_temperatures": True})
# venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=0.995)
# model = PPO("MlpPolicy", venv, n_steps=1024, batch_size=512, gamma=0.995,
#             gae_lambda=0.95, learning_rate=3e-4, ent_coef=0.0, seed=0, verbose=1)
# model.learn(total_timesteps=3_000_000)     # about 10 min of env steps on 8 cores
# model.save("ppo_wrist"); venv.save("ppo_wrist_norm.pkl")
# ```
#
# * **Discount**: the TCAs' thermal time constant is ~18 s (180 steps); `gamma = 0.995`
#   (a 200-step horizon) lets the agent see the consequence of heating now.
# * **Observation**: `observe_temperatures=True` adds the guard's *estimated* temperatures
#   (what a rig has: there is no temperature sensor), normalised by `T_max`.
# * **Safety**: train and deploy behind the guard (`safety_guard=True`, the default): the
#   policy then learns inside the power bound it will run under. With
#   `safety_guard=False` it must learn `T_max` from the termination penalty.
# * **Robustness**: the default randomisation is a sweep spec; pass your own
#   (`randomization="my_spec.toml"`, docs/sweep.md) to train on the spread you measured
#   (e.g. with `tcawrist identify` on several TCAs), and evaluate on held-out seeds and on
#   a `tcawrist sweep` study with the same spec.
# * **Compare** with `nmpc-ekf` on the same cases: `reset(options={"inputs": case})` runs
#   a sweep case's inputs.
