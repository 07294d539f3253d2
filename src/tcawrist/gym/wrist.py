"""``tcawrist/Wrist-v0``: the wrist as a Gymnasium environment, with domain randomisation.

One episode is one :class:`~tcawrist.experiments.scenario.Scenario` driven by the agent
instead of a controller. Each period does what the one closed loop
(:func:`tcawrist.control.loop.run_closed_loop`) does, in the same order::

    action a in [0, 1]^3 --> u = a * spec.max_power_W --> ThermalGuard.filter (optional)
        --> plant.apply(u) -> u_applied --> guard.advance(u_applied) --> plant.advance()

with the loop's :class:`~tcawrist.sim.plant.SimulatedPlant` (its integrator, its IMU
model) and :class:`~tcawrist.control.safety.ThermalGuard`, through their public API only.

* **Observation** (``float32``, :attr:`WristEnv.observation_names`): the measured pose
  as its top-view point ``theta (cos phi, sin phi)`` (rad; the IMU model's output), the
  reference's top-view point now and at each ``preview_s`` ahead (rad), the previous
  applied input as a fraction of ``max_power_W``, and with ``observe_temperatures`` the
  guard's *estimated* temperatures as ``(T_est - T_amb) / (T_max - T_amb)`` (a rig has
  no temperature sensor: the estimate is what a deployed policy can know).
* **Reward** per period, from the true state at its end::

      r = - e / error_scale_deg                                   (tracking)
          - power_weight * mean_i(u_applied_i / max_power_W_i)    (power)
          - heat_weight * sum_i max(0, (T_i - T_soft) / heat_margin_K)^2   (heat)

  with ``e`` the top-view distance of the true pose from the reference (degrees, the
  metric of :mod:`tcawrist.control.metrics`) and ``T_soft = T_max - heat_margin_K``. An
  episode that ends by overheating also gets ``- overheat_cost`` per period it did not
  reach, so that ending early never pays.
* **Termination** when a TRUE TCA temperature exceeds ``T_max`` (the plant's
  ``supply.max_temperature_C``): a destroyed TCA. **Truncation** at the reference's end
  (lead-in plus trajectory, the scenario's ``run_duration_s``).
* **Domain randomisation**: each :meth:`~WristEnv.reset` draws one case of a
  ``tcawrist sweep`` spec (:mod:`tcawrist.sweep.spec`) with the sweep's own functions
  (:func:`~tcawrist.sweep.cases.case_inputs`, :func:`~tcawrist.sweep.cases.resolve`,
  hence :func:`~tcawrist.sweep.cases.perturbed_params`): its random inputs and relative
  parameter errors, and one grid point chosen uniformly. The draw follows from the
  environment's ``np_random`` (seeded by ``reset(seed=...)``); the case's inputs and the
  plant's effective parameters are in the reset ``info``.
* **The guard** is on by default (``safety_guard=True``): the agent's request passes the
  same filter as every controller's, so a policy trained with it is the policy that
  would run behind it on a rig, and the guard's model is the nominal one (the plant is a
  perturbed twin, so it can still overheat). ``safety_guard=False`` sends the request to
  the plant as it is: the agent must learn the thermal limit from the termination.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from tcawrist.control.safety import ThermalGuard
from tcawrist.experiments.scenario import Scenario, Start
from tcawrist.gym.common import (
    check_non_negative,
    check_positive,
    check_preview,
    guarded_step,
    heat_penalty,
    merge_options,
)
from tcawrist.model import WristModel
from tcawrist.model.kinematics import top_view
from tcawrist.model.statics import settled_rest_state
from tcawrist.sim.plant import SimulatedPlant
from tcawrist.sweep.cases import case_inputs, resolve
from tcawrist.sweep.spec import SCENARIO_DEFAULTS, SweepSpec, load_spec, parse_spec

__all__ = ["WristEnv", "WristEnvConfig", "DEFAULT_SPEC_TOML", "default_spec"]

_RAD2DEG = 180.0 / math.pi
#: Bounds of the temperature feature (T_est - T_amb) / (T_max - T_amb); values are clipped.
TEMPERATURE_FEATURE_BOUNDS = (-0.5, 2.0)

#: The randomisation of ``tcawrist/Wrist-v0`` when none is given: a sweep spec (docs/sweep.md).
DEFAULT_SPEC_TOML = """\
[study]
name = "wrist-v0"
description = "Domain randomisation of tcawrist/Wrist-v0: perturbed twins of `calibrated`"

[base]
model = "calibrated"         # the nominal model (the guard's, and the estimate's)
plant = "calibrated"         # the plant before the errors below
twin = true                  # plus the twin preset's unmodelled effects
trajectory = "circle"
trajectory_options = { period_s = 60 }
lead_in_s = 5
dt_s = 0.1
method = "rk4"
start = "settled"

[grid.trajectory_options]    # one grid point per episode, chosen uniformly
radius_deg = [10, 15, 20]

[random.load_kg]
dist = "uniform"
low = 0.0
high = 0.05

[random.wind_factor]         # airflow on the plant's conductance
dist = "uniform"
low = 1.0
high = 1.3

[random.imu_noise_deg]
dist = "uniform"
low = 0.0
high = 0.2

[errors.k]                   # stiffness, one error per TCA
dist = "normal"
std = 0.05
per_tca = true

[errors.c]                   # thermal force coefficient, per TCA
dist = "normal"
std = 0.05
per_tca = true

[errors.lambda]              # conductance, per TCA
dist = "lognormal"
median = 1.0
sigma = 0.1
per_tca = true

[errors.C_th]                # thermal mass, common
dist = "uniform"
low = -0.1
high = 0.1
"""


def default_spec() -> SweepSpec:
    """The default randomisation (:data:`DEFAULT_SPEC_TOML`) as a validated sweep spec."""
    return parse_spec(DEFAULT_SPEC_TOML, root=Path.cwd())


@dataclass(frozen=True)
class WristEnvConfig:
    """Options of :class:`WristEnv` (each is also a keyword of ``gymnasium.make``).

    Attributes
    ----------
    randomization
        The distribution of plants and scenarios: a ``tcawrist sweep`` spec file, a
        :class:`~tcawrist.sweep.spec.SweepSpec`, or ``None`` for :data:`DEFAULT_SPEC_TOML`.
        Its ``controller`` and ``[study]`` seed and samples are not used (the agent is
        the controller; the environment draws one sample per episode).
    randomize
        ``False``: every episode is the spec's base scenario (nominal twin, no draws, no
        grid); the IMU noise seed still follows ``np_random``.
    scenario
        Scenario inputs that replace the spec's base and draws (keys of
        :data:`tcawrist.sweep.spec.SCENARIO_DEFAULTS`, or ``opt.<option>`` for a
        trajectory option), e.g. ``{"duration_s": 10.0, "lead_in_s": 0.0}``.
    preview_s
        Reference preview offsets (s), each a positive whole number of periods.
    observe_temperatures
        Add the guard's estimated temperatures to the observation.
    safety_guard
        Filter the request with the loop's :class:`~tcawrist.control.safety.ThermalGuard`.
    error_scale_deg
        Top-view error that costs 1 per period (degrees).
    power_weight
        Cost of all channels at full power for one period.
    heat_weight, heat_margin_K
        Cost of a TRUE temperature ``heat_margin_K`` above ``T_max - heat_margin_K``
        (quadratic from there; K).
    overheat_cost
        Cost per period left when an episode terminates by overheating.
    substeps
        RK4 steps of the plant per period (the loop's default, 20).
    """

    randomization: str | Path | SweepSpec | None = None
    randomize: bool = True
    scenario: Mapping[str, Any] = field(default_factory=dict)
    preview_s: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0)
    observe_temperatures: bool = False
    safety_guard: bool = True
    error_scale_deg: float = 10.0
    power_weight: float = 0.1
    heat_weight: float = 1.0
    heat_margin_K: float = 20.0
    overheat_cost: float = 5.0
    substeps: int = 20

    def __post_init__(self) -> None:
        object.__setattr__(self, "preview_s", tuple(float(p) for p in self.preview_s))
        object.__setattr__(self, "scenario", dict(self.scenario))
        check_positive(self, "error_scale_deg", "heat_margin_K")
        check_non_negative(self, "power_weight", "heat_weight", "overheat_cost")
        check_preview(self)
        if self.substeps < 1:
            raise ValueError(f"WristEnvConfig.substeps must be >= 1, got {self.substeps}")
        bad = [k for k in self.scenario
               if k not in SCENARIO_DEFAULTS and not k.startswith("opt.")]
        if bad:
            raise ValueError(f"WristEnvConfig.scenario: unknown input(s) {bad} (known: "
                             f"{', '.join(SCENARIO_DEFAULTS)}, opt.<option>)")


def _load_spec(randomization: str | Path | SweepSpec | None) -> SweepSpec:
    if randomization is None:
        return default_spec()
    if isinstance(randomization, SweepSpec):
        return randomization
    return load_spec(randomization)


class WristEnv(gymnasium.Env):
    """The TCA wrist under an agent's heater powers (see the module docstring).

    Parameters
    ----------
    config
        Options; default :class:`WristEnvConfig`.
    render_mode
        ``None`` or ``"rgb_array"`` (the live view of :mod:`tcawrist.viz.live` as an
        RGB image of the episode so far).
    **options
        Fields of :class:`WristEnvConfig` replacing those of ``config``.

    Attributes
    ----------
    scenario : Scenario
        The scenario of the current episode (after :meth:`reset`).
    plant : SimulatedPlant
        The plant of the current episode.
    guard : ThermalGuard
        The thermal guard and estimate of the current episode.
    episode_params : dict
        The case inputs drawn for the current episode (also ``info["params"]``).
    observation_names : tuple of str
        Name of each observation entry.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: WristEnvConfig | None = None, *,
                 render_mode: str | None = None, **options: Any) -> None:
        cfg = merge_options("WristEnv", config if config is not None else WristEnvConfig(),
                            options)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"WristEnv: render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.config = cfg
        self.render_mode = render_mode
        spec = _load_spec(cfg.randomization)
        if not cfg.randomize:
            spec = dataclasses.replace(spec, grid=(), random=(), errors=(), samples=1)
        self._spec = spec
        self._n_grid = spec.n_grid
        dt = float(cfg.scenario.get("dt_s", spec.base_inputs["dt_s"]))
        steps = [p / dt for p in cfg.preview_s]
        if any(abs(s - round(s)) > 1e-6 for s in steps):
            raise ValueError(f"WristEnvConfig.preview_s: {cfg.preview_s} s must be whole "
                             f"periods of dt = {dt} s")
        self._preview = np.asarray([round(s) for s in steps], dtype=np.intp)
        self._offsets = np.concatenate([[0], self._preview]).astype(np.intp)
        self._observe_T = cfg.observe_temperatures
        self._dt = dt

        names = ["meas_x_rad", "meas_y_rad", "ref_x_rad", "ref_y_rad"]
        for p in cfg.preview_s:
            names += [f"ref_x_{p:g}s_rad", f"ref_y_{p:g}s_rad"]
        names += ["u1_prev", "u2_prev", "u3_prev"]
        if cfg.observe_temperatures:
            names += ["T1_est", "T2_est", "T3_est"]
        self.observation_names = tuple(names)
        n_pose = 4 + 2 * len(cfg.preview_s)
        low = np.full(len(names), -math.pi, dtype=np.float32)
        high = np.full(len(names), math.pi, dtype=np.float32)
        low[n_pose:n_pose + 3], high[n_pose:n_pose + 3] = 0.0, 1.0
        if cfg.observe_temperatures:
            low[n_pose + 3:], high[n_pose + 3:] = TEMPERATURE_FEATURE_BOUNDS
        self._n_pose = n_pose
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32)
        self._obs_low, self._obs_high = low, high
        self._use_guard = cfg.safety_guard or cfg.observe_temperatures
        self.scenario: Scenario | None = None
        self.plant: SimulatedPlant | None = None
        self.guard: ThermalGuard | None = None
        self.episode_params: dict[str, Any] = {}
        self._k = 0
        self._n = 0
        self._rows: list[dict[str, float]] = []
        self._view: Any = None

    # ------------------------------------------------------------------ episode
    def _draw_inputs(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        rng = self.np_random
        draw_seed = int(rng.integers(0, 2**31 - 1))
        point = int(rng.integers(0, self._n_grid))
        imu_seed = int(rng.integers(0, 2**31 - 1))
        if options and "inputs" in options:
            inputs = dict(case_inputs(dataclasses.replace(
                self._spec, grid=(), random=(), errors=(), samples=1))[0])
            inputs.update(options["inputs"])
        else:
            spec = dataclasses.replace(self._spec, seed=draw_seed, samples=1)
            inputs = dict(case_inputs(spec)[point])
            inputs["seed"] = imu_seed
        inputs.update(self.config.scenario)
        return inputs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Draw a plant and scenario, start the episode; return ``(observation, info)``.

        Parameters
        ----------
        seed
            Seeds ``np_random``, from which the episode's draws follow.
        options
            ``{"inputs": {...}}``: run these case inputs (e.g. ``info["params"]`` of an
            earlier episode, or a row of a sweep study) over the spec's base instead of a
            draw.

        Returns
        -------
        observation, info
            ``info["params"]``: the case inputs (relative errors ``rel.*``, payload,
            airflow, IMU noise, seed ...); ``info["plant"]``: the plant's effective
            per-TCA values (:meth:`~tcawrist.params.WristParams.effective_tca`), payload,
            ambient, ``T_max`` and ``P_max``; ``info["episode_steps"]``.
        """
        super().reset(seed=seed)
        if options:
            unknown = sorted(set(options) - {"inputs"})
            if unknown:
                raise ValueError(f"WristEnv.reset: unknown option(s) {unknown} (known: "
                                 f"inputs)")
        inputs = self._draw_inputs(options)
        sc = resolve(inputs, self._spec.root)
        if not math.isclose(sc.dt_s, self._dt, rel_tol=1e-12):
            raise ValueError(f"WristEnv.reset: inputs change dt_s to {sc.dt_s} s; the "
                             f"environment was built for {self._dt} s")
        plant_params = sc.plant_params()
        model = WristModel(plant_params)
        plant = SimulatedPlant(model, dt=sc.dt_s, method=sc.method,
                               substeps=self.config.substeps, imu=sc.imu, seed=sc.seed,
                               max_power_W=sc.max_power_W)
        x0 = settled_rest_state(model) if sc.start is Start.SETTLED else model.rest_state()
        # the same guard as the scenario runs behind (its model error included)
        guard = ThermalGuard.for_model_error(sc.model_params(), sc.dt_s, sc.guard_model_error)
        guard.set_power_limits(plant.spec.max_power_W)
        guard.reset(x0[4:7])
        meas = plant.reset(x0)

        n = int(round(sc.run_duration_s / sc.dt_s))
        t = sc.dt_s * np.arange(n + 1 + int(self._preview.max(initial=0)))
        self._reference = sc.reference()
        rth, rph = self._reference.at(t)
        self._ref_xy = top_view(rth, rph)
        self.scenario, self.plant, self.guard = sc, plant, guard
        self.episode_params = dict(inputs)
        self._k, self._n = 0, n
        self._p_max = plant.spec.max_power_W.copy()
        self._inv_p_max = 1.0 / self._p_max
        self._t_max = plant_params.supply.max_temperature_C
        self._t_amb = guard.t_amb
        self._t_soft = self._t_max - self.config.heat_margin_K
        self._t_span = guard.t_max - guard.t_amb
        self._u_prev = np.zeros(3)
        self._meas = np.asarray(meas, float)
        if self.render_mode is not None:
            self._rows = [self._row(plant.state, self._meas, self._u_prev, 0)]
        eff = plant_params.effective_tca()
        info = {
            "params": dict(inputs),
            "plant": {"k_N_per_m": eff["k"], "c_N_per_K": eff["c"],
                      "C_th_J_per_K": eff["C_th"], "lambda_W_per_K": eff["lam"],
                      "b_N_s_per_m": eff["b"], "payload_kg": plant_params.mass.payload_kg,
                      "ambient_C": plant_params.environment.ambient_C,
                      "max_temperature_C": self._t_max,
                      "max_power_W": tuple(float(v) for v in self._p_max)},
            "episode_steps": n,
            "t_s": 0.0,
        }
        return self._observation(), info

    def _observation(self) -> np.ndarray:
        k, npose = self._k, self._n_pose
        obs = np.empty(self.observation_space.shape, dtype=np.float32)
        th, ph = float(self._meas[0]), float(self._meas[1])
        obs[0], obs[1] = th * math.cos(ph), th * math.sin(ph)
        obs[2:npose] = self._ref_xy[k + self._offsets].ravel()
        obs[npose:npose + 3] = self._u_prev * self._inv_p_max
        if self._observe_T:
            obs[npose + 3:] = (self.guard.temperatures - self._t_amb) / self._t_span
        np.maximum(obs, self._obs_low, out=obs)
        np.minimum(obs, self._obs_high, out=obs)
        return obs

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the action's powers for one period (0.1 s by default).

        Parameters
        ----------
        action
            Three fractions of ``max_power_W`` in ``[0, 1]`` (values outside are clipped;
            NaN is 0).

        Returns
        -------
        observation, reward, terminated, truncated, info
            ``info``: ``t_s``, ``tracking_error_deg`` (true pose), ``max_temperature_C``
            (true), ``applied_W`` and ``guard_clipped`` (whether the guard reduced the
            request).
        """
        if self.plant is None:
            raise RuntimeError("WristEnv.step: call reset() first")
        if self._k >= self._n:
            raise RuntimeError("WristEnv.step: the episode has ended; call reset()")
        cfg = self.config
        guard, plant = self.guard, self.plant
        applied = guarded_step(action, self._p_max, guard, plant, cfg.safety_guard,
                               self._use_guard)
        self._meas = plant.advance()
        x = plant.state
        self._k += 1
        k = self._k
        self._u_prev = applied

        rx, ry = self._ref_xy[k]
        th, ph = float(x[0]), float(x[1])
        err_deg = math.hypot(th * math.cos(ph) - rx, th * math.sin(ph) - ry) * _RAD2DEG
        T = x[4:7]
        t_hot = float(T.max())
        reward = -err_deg / cfg.error_scale_deg
        if cfg.power_weight:
            reward -= cfg.power_weight * float(applied @ self._inv_p_max) / 3.0
        if cfg.heat_weight and t_hot > self._t_soft:
            reward -= cfg.heat_weight * heat_penalty(T, self._t_soft, cfg.heat_margin_K)
        terminated = t_hot > self._t_max
        if terminated:
            reward -= cfg.overheat_cost * (self._n - k)
            self._n = k  # the episode is over
        truncated = (not terminated) and k >= self._n
        if self.render_mode is not None:
            self._rows.append(self._row(x, self._meas, applied, k))
        info = {"t_s": k * self._dt, "tracking_error_deg": err_deg,
                "max_temperature_C": t_hot, "applied_W": applied.copy(),
                "guard_clipped": bool(cfg.safety_guard and guard.clipped.any())}
        return self._observation(), float(reward), bool(terminated), truncated, info

    # ------------------------------------------------------------------ rendering
    def _row(self, x: np.ndarray, meas: np.ndarray, u: np.ndarray, k: int) -> dict[str, float]:
        """A log row (file units) of the episode so far, for the live view."""
        ref_t, ref_p = (float(v) for v in self._reference.at(np.asarray(k * self._dt)))
        row = {"t_s": k * self._dt, "theta_deg": x[0] * _RAD2DEG, "phi_deg": x[1] * _RAD2DEG,
               "meas_theta_deg": float(meas[0]) * _RAD2DEG,
               "meas_phi_deg": float(meas[1]) * _RAD2DEG,
               "ref_theta_deg": ref_t * _RAD2DEG, "ref_phi_deg": ref_p * _RAD2DEG}
        for i in range(3):
            row[f"T{i + 1}_C"] = float(x[4 + i])
            row[f"T{i + 1}_est_C"] = float(self.guard.temperatures[i])
            row[f"P{i + 1}_W"] = float(u[i])
        return row

    def render(self) -> np.ndarray | None:
        """The live view of the episode so far as an ``(H, W, 3)`` ``uint8`` image."""
        if self.render_mode is None:
            return None
        from tcawrist.viz.live import LiveView

        if self._view is None:
            self._view = LiveView(t_max_C=self._t_max, window=False)
        self._view.clear()
        for row in self._rows:
            self._view.add(row)
        return self._view.render()[..., :3].copy()

    def close(self) -> None:
        """Release the live view (rendering) if any; safe to call twice."""
        self._view = None
