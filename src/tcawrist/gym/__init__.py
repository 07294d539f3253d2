"""A Gymnasium environment of the TCA wrist: ``tcawrist/Wrist-v0`` (extra ``tcawrist[gym]``).

Importing this package registers the environment id with Gymnasium::

    import gymnasium as gym
    import tcawrist.gym  # noqa: F401  (registers tcawrist/Wrist-v0)

    env = gym.make("tcawrist/Wrist-v0", observe_temperatures=True)
    vec = gym.make_vec("tcawrist/Wrist-v0", num_envs=4, vectorization_mode="async")

``gym.make("tcawrist.gym:tcawrist/Wrist-v0")`` imports the package itself. The
environment steps the loop's :class:`~tcawrist.sim.plant.SimulatedPlant` behind the
loop's :class:`~tcawrist.control.safety.ThermalGuard`, and draws a plant per episode from
a ``tcawrist sweep`` spec (docs/gym.md).
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError("tcawrist.gym needs Gymnasium: pip install 'tcawrist[gym]'") from exc

from tcawrist.gym.wrist import DEFAULT_SPEC_TOML, WristEnv, WristEnvConfig, default_spec

__all__ = ["WristEnv", "WristEnvConfig", "default_spec", "DEFAULT_SPEC_TOML", "ENV_ID"]

#: Registered id of the wrist environment.
ENV_ID = "tcawrist/Wrist-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="tcawrist.gym.wrist:WristEnv",
                       nondeterministic=False)
