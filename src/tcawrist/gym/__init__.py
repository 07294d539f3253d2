"""Gymnasium environments of the TCA wrist and arm (extra ``tcawrist[gym]``).

Importing this package registers ``tcawrist/Wrist-v0`` and ``tcawrist/Arm-v0`` with
Gymnasium::

    import gymnasium as gym
    import tcawrist.gym  # noqa: F401  (registers tcawrist/Wrist-v0, tcawrist/Arm-v0)

    env = gym.make("tcawrist/Wrist-v0", observe_temperatures=True)
    vec = gym.make_vec("tcawrist/Wrist-v0", num_envs=4, vectorization_mode="async")

``gym.make("tcawrist.gym:tcawrist/Wrist-v0")`` imports the package itself. The
environment steps the loop's :class:`~tcawrist.sim.plant.SimulatedPlant` behind the
loop's :class:`~tcawrist.control.safety.ThermalGuard`, and draws a plant per episode from
a ``tcawrist sweep`` spec (docs/gym.md). ``tcawrist/Arm-v0``
(:class:`~tcawrist.gym.arm.ArmEnv`) steps the multi-segment arm's
:class:`~tcawrist.sim.arm_plant.ArmPlant` behind its 3N-channel thermal guard and tracks a
tip reference, with per-module parameter spreads.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError("tcawrist.gym needs Gymnasium: pip install 'tcawrist[gym]'") from exc

from tcawrist.gym.arm import ARM_ENV_ID, ArmEnv, ArmEnvConfig
from tcawrist.gym.wrist import DEFAULT_SPEC_TOML, WristEnv, WristEnvConfig, default_spec

__all__ = ["WristEnv", "WristEnvConfig", "default_spec", "DEFAULT_SPEC_TOML", "ENV_ID",
           "ArmEnv", "ArmEnvConfig", "ARM_ENV_ID"]

#: Registered id of the wrist environment.
ENV_ID = "tcawrist/Wrist-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="tcawrist.gym.wrist:WristEnv",
                       nondeterministic=False)

if ARM_ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ARM_ENV_ID, entry_point="tcawrist.gym.arm:ArmEnv",
                       nondeterministic=False)
