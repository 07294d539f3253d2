"""``tcawrist/Arm-v0``: the multi-segment arm as a Gymnasium environment.

One episode is one tip reference of :mod:`tcawrist.control.arm_references` (by default the
paper's circle, 50 mm radius and 180 s period, after a lead-in at its start point) driven
by the agent instead of a controller. Each period does what the one closed loop
(:func:`tcawrist.control.loop.run_closed_loop`) does with an arm, in the same order::

    action a in [0, 1]^3N --> u = a * spec.max_power_W --> ArmThermalGuard.filter (optional)
        --> plant.apply(u) -> u_applied --> guard.advance(u_applied) --> plant.advance()

with :class:`~tcawrist.sim.arm_plant.ArmPlant` (the coupled model, RK4, one IMU per
module) and :class:`~tcawrist.control.arm_safety.ArmThermalGuard`, through their public
API only. Channels are module-major (module 1's three TCAs first), as in the plant.

* **Observation** (``float32``, :attr:`ArmEnv.observation_names`): each module's measured
  pose as its top-view point ``theta_i (cos phi_i, sin phi_i)`` (rad; the IMU model's
  output, relative to the module's own base), the measured tip's top-view point (mm; the
  forward kinematics of the measured poses on the nominal arm), the reference tip's
  top-view point now and at each ``preview_s`` ahead (mm), the previous applied input as
  a fraction of ``max_power_W`` (3N) and, with ``observe_temperatures``, the guard's
  *estimated* temperatures as ``(T_est - T_amb) / (T_max - T_amb)`` (3N).
* **Reward** per period, from the true state at its end::

      r = - e_tip / error_scale_mm                                 (tracking)
          - power_weight * mean_j(u_applied_j / max_power_W_j)     (power, over 3N)
          - heat_weight * sum_j max(0, (T_j - T_soft_j) / heat_margin_K)^2   (heat)

  with ``e_tip`` the top-view distance of the TRUE tip from the reference tip (mm, the
  metric of :mod:`tcawrist.control.arm_metrics`) and ``T_soft_j = T_max_j -
  heat_margin_K``. An episode that ends by overheating also gets ``- overheat_cost`` per
  period it did not reach.
* **Termination** when the TRUE temperature of any TCA exceeds its module's ``T_max``
  (``supply.max_temperature_C``). **Truncation** at the reference's end (lead-in plus
  path, or ``lead_in_s + duration_s``).
* **Domain randomisation** (no sweep spec has an arm form yet): per module ``i`` and per
  parameter ``p`` of ``k``, ``c``, ``lambda``, ``C_th``, a relative error
  ``e ~ U(-spread_p, +spread_p)`` multiplies that module's three TCAs' twin scale of
  ``p``; optionally a tip payload ``U(payload_g)`` and an IMU noise ``U(imu_noise_deg)``.
  The draw follows from ``np_random`` (seeded by ``reset(seed=...)``) and is in the reset
  ``info``.
* **The guard** is on by default, on the *nominal* arm (the plant is a perturbed twin):
  the policy learns inside the bound it would meet behind the guard on a rig.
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

from tcawrist.arm_params import ArmParams, load_arm
from tcawrist.control.arm_references import TaskReference, make_arm_reference
from tcawrist.control.arm_safety import ArmThermalGuard
from tcawrist.gym.common import (
    check_non_negative,
    check_positive,
    check_preview,
    guarded_step,
    heat_penalty,
    merge_options,
)
from tcawrist.model import kinematics as kin
from tcawrist.model.arm import ArmModel
from tcawrist.sim.arm_plant import ArmPlant
from tcawrist.sim.sensors import ImuModel

__all__ = ["ArmEnv", "ArmEnvConfig", "ARM_ENV_ID", "DEFAULT_SPREAD", "SPREAD_SCALES"]

#: Registered id of the arm environment.
ARM_ENV_ID = "tcawrist/Arm-v0"
#: Bounds of the temperature feature (T_est - T_amb) / (T_max - T_amb); values are clipped.
TEMPERATURE_FEATURE_BOUNDS = (-0.5, 2.0)
#: Randomised parameters and the twin scale (:class:`tcawrist.params.TwinEffects`) each
#: relative error multiplies, per module.
SPREAD_SCALES: dict[str, str] = {"k": "stiffness_scale", "c": "thermal_force_scale",
                                 "lambda": "conductance_scale", "C_th": "thermal_mass_scale"}
#: Default per-module relative half-widths of the uniform errors.
DEFAULT_SPREAD: dict[str, float] = {"k": 0.05, "c": 0.05, "lambda": 0.1, "C_th": 0.1}


def _load(arm: str | Path | ArmParams) -> ArmParams:
    return arm if isinstance(arm, ArmParams) else load_arm(arm)


def _range(name: str, v: Any) -> tuple[float, float]:
    lo, hi = (float(x) for x in v)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
        raise ValueError(f"ArmEnvConfig.{name} must be a range (low, high) with "
                         f"0 <= low <= high, got {v!r}")
    return lo, hi


@dataclass(frozen=True)
class ArmEnvConfig:
    """Options of :class:`ArmEnv` (each is also a keyword of ``gymnasium.make``).

    Attributes
    ----------
    arm
        The nominal arm (the guard's model, the IK's and the measured tip's geometry): an
        arm preset name (``"arm3"``), an arm file, or :class:`~tcawrist.arm_params.ArmParams`.
    plant
        The plant's arm before the randomisation; ``None``: the digital twin of ``arm``
        (:func:`tcawrist.experiments.arm.arm_twin`).
    trajectory
        Tip path in :data:`~tcawrist.control.arm_references.ARM_TRAJECTORIES`
        (``"circle"``: 50 mm, 180 s; ``"square"``: 80 mm side, 200 s; ...).
    trajectory_options
        Overrides of the path's fields (``radius_mm``, ``side_mm``, ``period_s``, ...).
    lead_in_s
        Hold the path's start point this long first (s).
    duration_s
        Path time per episode after the lead-in (s, at most the path's duration);
        ``None``: the whole path.
    preview_s
        Reference preview offsets (s), each a positive whole number of periods.
    observe_temperatures
        Add the guard's estimated temperatures (3N) to the observation.
    safety_guard
        Filter the request with :class:`~tcawrist.control.arm_safety.ArmThermalGuard`.
    randomize
        ``False``: every episode runs ``plant`` as given, no payload added, a perfect IMU.
    spread
        Per-module relative half-width of the uniform error of each of ``k``, ``c``,
        ``lambda``, ``C_th`` (missing keys: 0), each in ``[0, 1)``.
    payload_g
        Range of the uniform tip payload added to the plant's (g).
    imu_noise_deg
        Range of the uniform IMU noise of every module (deg, one draw per episode).
    error_scale_mm
        Top-view tip error that costs 1 per period (mm).
    power_weight
        Cost of all channels at full power for one period.
    heat_weight, heat_margin_K
        Cost of a TRUE temperature ``heat_margin_K`` above ``T_max - heat_margin_K``
        (quadratic from there; K).
    overheat_cost
        Cost per period left when an episode terminates by overheating.
    substeps
        RK4 steps of the plant per period (the plant's default, 40).
    dt_s
        Control period (s).
    """

    arm: str | Path | ArmParams = "arm3"
    plant: str | Path | ArmParams | None = None
    trajectory: str = "circle"
    trajectory_options: Mapping[str, float] = field(default_factory=dict)
    lead_in_s: float = 5.0
    duration_s: float | None = None
    preview_s: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0)
    observe_temperatures: bool = False
    safety_guard: bool = True
    randomize: bool = True
    spread: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_SPREAD))
    payload_g: tuple[float, float] = (0.0, 0.0)
    imu_noise_deg: tuple[float, float] = (0.0, 0.2)
    error_scale_mm: float = 10.0
    power_weight: float = 0.1
    heat_weight: float = 1.0
    heat_margin_K: float = 20.0
    overheat_cost: float = 5.0
    substeps: int = 40
    dt_s: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "preview_s", tuple(float(p) for p in self.preview_s))
        object.__setattr__(self, "trajectory_options", dict(self.trajectory_options))
        spread = dict(self.spread)
        unknown = sorted(set(spread) - set(SPREAD_SCALES))
        if unknown:
            raise ValueError(f"ArmEnvConfig.spread: unknown parameter(s) {unknown} (known: "
                             f"{', '.join(SPREAD_SCALES)})")
        for k, v in spread.items():
            if not (math.isfinite(float(v)) and 0 <= float(v) < 1):
                raise ValueError(f"ArmEnvConfig.spread[{k!r}] must be in [0, 1), got {v}")
        object.__setattr__(self, "spread", {k: float(spread.get(k, 0.0))
                                            for k in SPREAD_SCALES})
        object.__setattr__(self, "payload_g", _range("payload_g", self.payload_g))
        object.__setattr__(self, "imu_noise_deg", _range("imu_noise_deg", self.imu_noise_deg))
        check_positive(self, "error_scale_mm", "heat_margin_K", "dt_s")
        check_non_negative(self, "power_weight", "heat_weight", "overheat_cost", "lead_in_s")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ValueError(f"ArmEnvConfig.duration_s must be > 0 s or None, got "
                             f"{self.duration_s}")
        check_preview(self)
        if self.substeps < 1:
            raise ValueError(f"ArmEnvConfig.substeps must be >= 1, got {self.substeps}")


class ArmEnv(gymnasium.Env):
    """The TCA arm under an agent's 3N heater powers (see the module docstring).

    Parameters
    ----------
    config
        Options; default :class:`ArmEnvConfig`.
    render_mode
        Only ``None`` (no rendering).
    **options
        Fields of :class:`ArmEnvConfig` replacing those of ``config``.

    Attributes
    ----------
    n_modules : int
        Modules N (the action has 3N entries).
    reference : TaskReference
        The tip reference (the same every episode).
    plant : ArmPlant
        The plant of the current episode.
    guard : ArmThermalGuard
        The thermal guard and estimate of the current episode.
    episode_params : dict
        The draw of the current episode (also ``info["params"]``).
    observation_names : tuple of str
        Name of each observation entry.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, config: ArmEnvConfig | None = None, *,
                 render_mode: str | None = None, **options: Any) -> None:
        cfg = merge_options("ArmEnv", config if config is not None else ArmEnvConfig(),
                            options)
        if render_mode is not None:
            raise ValueError(f"ArmEnv: render_mode must be None, got {render_mode!r}")
        self.config = cfg
        self.render_mode = render_mode
        self._arm = _load(cfg.arm)
        if cfg.plant is None:
            from tcawrist.experiments.arm import arm_twin

            self._plant_arm = arm_twin(self._arm)
        else:
            self._plant_arm = _load(cfg.plant)
        n = self._arm.n_modules
        if self._plant_arm.n_modules != n:
            raise ValueError(f"ArmEnv: the plant has {self._plant_arm.n_modules} modules, "
                             f"the arm {n}")
        self.n_modules = n
        self._model = ArmModel(self._arm)  # the nominal geometry (measured tip)
        ref = make_arm_reference(cfg.trajectory, self._arm, lead_in_s=cfg.lead_in_s,
                                 **cfg.trajectory_options)
        self.reference: TaskReference = ref
        path_s = ref.path.duration if cfg.duration_s is None else cfg.duration_s
        if path_s > ref.path.duration + 1e-9:
            raise ValueError(f"ArmEnvConfig.duration_s: {cfg.duration_s} s is longer than "
                             f"the {cfg.trajectory} path's {ref.path.duration} s")
        dt = cfg.dt_s
        steps = [p / dt for p in cfg.preview_s]
        if any(abs(s - round(s)) > 1e-6 for s in steps):
            raise ValueError(f"ArmEnvConfig.preview_s: {cfg.preview_s} s must be whole "
                             f"periods of dt = {dt} s")
        self._dt = dt
        self._n = int(round((cfg.lead_in_s + path_s) / dt))
        self._offsets = np.concatenate([[0], [round(s) for s in steps]]).astype(np.intp)
        t = dt * np.arange(self._n + 1 + int(self._offsets.max()))
        self._ref_mm = ref.tip_xy(t) * 1e3  # (n + 1 + preview, 2)

        names: list[str] = []
        for i in range(1, n + 1):
            names += [f"meas_x{i}_rad", f"meas_y{i}_rad"]
        names += ["meas_tip_x_mm", "meas_tip_y_mm", "ref_tip_x_mm", "ref_tip_y_mm"]
        for p in cfg.preview_s:
            names += [f"ref_tip_x_{p:g}s_mm", f"ref_tip_y_{p:g}s_mm"]
        names += [f"u{j}_prev" for j in range(1, 3 * n + 1)]
        if cfg.observe_temperatures:
            names += [f"T{j}_est" for j in range(1, 3 * n + 1)]
        self.observation_names = tuple(names)
        reach_mm = self._arm.straight_length_m * 1e3
        low = np.empty(len(names), dtype=np.float32)
        high = np.empty(len(names), dtype=np.float32)
        low[:2 * n], high[:2 * n] = -math.pi, math.pi
        self._i_tip = 2 * n
        self._i_u = 2 * n + 4 + 2 * len(cfg.preview_s)
        low[self._i_tip:self._i_u], high[self._i_tip:self._i_u] = -reach_mm, reach_mm
        low[self._i_u:self._i_u + 3 * n], high[self._i_u:self._i_u + 3 * n] = 0.0, 1.0
        if cfg.observe_temperatures:
            low[self._i_u + 3 * n:], high[self._i_u + 3 * n:] = TEMPERATURE_FEATURE_BOUNDS
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(0.0, 1.0, shape=(3 * n,), dtype=np.float32)
        self._obs_low, self._obs_high = low, high
        self._use_guard = cfg.safety_guard or cfg.observe_temperatures
        self._t_max = np.repeat([m.wrist.supply.max_temperature_C
                                 for m in self._plant_arm.modules], 3)
        self.plant: ArmPlant | None = None
        self.guard: ArmThermalGuard | None = None
        self.episode_params: dict[str, Any] = {}
        self._k = 0
        self._end = 0

    # ------------------------------------------------------------------ episode
    def _draw(self) -> dict[str, Any]:
        """The episode's draw from ``np_random`` (the same stream whatever the options)."""
        cfg, rng, n = self.config, self.np_random, self.n_modules
        errs = {p: rng.uniform(-s, s, n) if s > 0 else np.zeros(n)
                for p, s in cfg.spread.items()}
        payload_g = float(rng.uniform(*cfg.payload_g))
        noise = float(rng.uniform(*cfg.imu_noise_deg))
        seed = int(rng.integers(0, 2**31 - 1))
        if not cfg.randomize:
            return {"payload_kg": 0.0, "imu_noise_deg": 0.0, "seed": seed}
        out: dict[str, Any] = {}
        for p, e in errs.items():
            for i in range(n):
                out[f"rel.{p}.m{i + 1}"] = float(e[i])
        out.update(payload_kg=payload_g * 1e-3, imu_noise_deg=noise, seed=seed)
        return out

    def _plant_params(self, draw: Mapping[str, Any]) -> ArmParams:
        """The plant's arm of a draw: per-module twin scales times ``1 + e``, payload."""
        base = self._plant_arm
        mods = []
        for i, m in enumerate(base.modules):
            tw = {}
            for p, scale in SPREAD_SCALES.items():
                e = float(draw.get(f"rel.{p}.m{i + 1}", 0.0))
                if e:
                    tw[scale] = tuple(s * (1.0 + e) for s in getattr(m.wrist.twin, scale))
            mods.append(dataclasses.replace(m, wrist=m.wrist.replace(twin=tw)) if tw else m)
        arm = base.with_modules(mods)
        extra = float(draw.get("payload_kg", 0.0))
        return arm.with_payload(arm.payload_kg + extra) if extra else arm

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Draw a plant, start the episode at rest; return ``(observation, info)``.

        Parameters
        ----------
        seed
            Seeds ``np_random``, from which the episode's draw follows.
        options
            ``{"params": {...}}``: run this draw (``info["params"]`` of an earlier
            episode) instead of a new one.

        Returns
        -------
        observation, info
            ``info["params"]``: the draw (``rel.<p>.m<i>``: module ``i``'s relative error
            of ``p``; ``payload_kg`` added at the tip; ``imu_noise_deg``; ``seed`` of the
            IMU noise); ``info["plant"]``: the plant's effective per-TCA values per module
            (``k_N_per_m[i]`` is module ``i + 1``'s three TCAs), tip payload, ambient,
            ``max_temperature_C`` and ``max_power_W`` per channel;
            ``info["episode_steps"]``.
        """
        super().reset(seed=seed)
        draw = self._draw()
        if options:
            unknown = sorted(set(options) - {"params"})
            if unknown:
                raise ValueError(f"ArmEnv.reset: unknown option(s) {unknown} (known: "
                                 f"params)")
            draw = dict(options["params"])
        cfg = self.config
        pparams = self._plant_params(draw)
        imu = ImuModel(noise_deg=float(draw.get("imu_noise_deg", 0.0)))
        plant = ArmPlant(ArmModel(pparams), cfg.dt_s, substeps=cfg.substeps, imu=imu,
                         seed=int(draw.get("seed", 0)))
        x0 = plant.settled_state()
        meas = plant.reset(x0)
        guard = ArmThermalGuard(self._arm, cfg.dt_s)
        guard.set_power_limits(plant.spec.max_power_W)
        guard.reset(x0[4 * self.n_modules:])
        self.plant, self.guard = plant, guard
        self.episode_params = dict(draw)
        self._k, self._end = 0, self._n
        self._p_max = plant.spec.max_power_W.copy()
        self._inv_p_max = 1.0 / self._p_max
        self._t_soft = self._t_max - cfg.heat_margin_K
        self._t_amb = guard.t_amb
        self._t_span = guard.t_max - guard.t_amb
        self._u_prev = np.zeros(3 * self.n_modules)
        self._meas = np.asarray(meas, float)
        eff = [m.wrist.effective_tca() for m in pparams.modules]
        info = {
            "params": dict(draw),
            "plant": {"k_N_per_m": tuple(e["k"] for e in eff),
                      "c_N_per_K": tuple(e["c"] for e in eff),
                      "C_th_J_per_K": tuple(e["C_th"] for e in eff),
                      "lambda_W_per_K": tuple(e["lam"] for e in eff),
                      "payload_kg": pparams.payload_kg,
                      "ambient_C": float(guard.t_amb),
                      "max_temperature_C": tuple(float(v) for v in self._t_max),
                      "max_power_W": tuple(float(v) for v in self._p_max)},
            "episode_steps": self._n,
            "t_s": 0.0,
        }
        return self._observation(), info

    def _tip_mm(self, model: ArmModel, q: np.ndarray) -> np.ndarray:
        return np.asarray(model.tip_position(q), float)[:2] * 1e3

    def _observation(self) -> np.ndarray:
        n, it, iu = self.n_modules, self._i_tip, self._i_u
        obs = np.empty(self.observation_space.shape, dtype=np.float32)
        th, ph = self._meas[0::2], self._meas[1::2]
        tx, ty = kin.tilt_from_pose(th, ph)
        obs[0:2 * n:2], obs[1:2 * n:2] = th * np.cos(ph), th * np.sin(ph)
        obs[it:it + 2] = self._tip_mm(self._model, np.stack([tx, ty], axis=-1).ravel())
        obs[it + 2:iu] = self._ref_mm[self._k + self._offsets].ravel()
        obs[iu:iu + 3 * n] = self._u_prev * self._inv_p_max
        if self.config.observe_temperatures:
            obs[iu + 3 * n:] = (self.guard.temperatures - self._t_amb) / self._t_span
        np.maximum(obs, self._obs_low, out=obs)
        np.minimum(obs, self._obs_high, out=obs)
        return obs

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the action's powers for one period (0.1 s by default).

        Parameters
        ----------
        action
            3N fractions of ``max_power_W`` in ``[0, 1]``, module-major (values outside
            are clipped; NaN is 0).

        Returns
        -------
        observation, reward, terminated, truncated, info
            ``info``: ``t_s``, ``tip_error_mm`` (true tip, top view),
            ``max_temperature_C`` (true), ``applied_W`` and ``guard_clipped`` (whether the
            guard reduced the request).
        """
        if self.plant is None:
            raise RuntimeError("ArmEnv.step: call reset() first")
        if self._k >= self._end:
            raise RuntimeError("ArmEnv.step: the episode has ended; call reset()")
        cfg, n = self.config, self.n_modules
        guard, plant = self.guard, self.plant
        applied = guarded_step(action, self._p_max, guard, plant, cfg.safety_guard,
                               self._use_guard)
        self._meas = np.asarray(plant.advance(), float)
        x = plant.x_internal
        self._k += 1
        k = self._k
        self._u_prev = applied

        tip = self._tip_mm(plant.model, x[:2 * n])
        err_mm = float(math.hypot(*(tip - self._ref_mm[k])))
        T = x[4 * n:]
        t_hot = float(T.max())
        reward = -err_mm / cfg.error_scale_mm
        if cfg.power_weight:
            reward -= cfg.power_weight * float(applied @ self._inv_p_max) / (3 * n)
        if cfg.heat_weight:
            reward -= cfg.heat_weight * heat_penalty(T, self._t_soft, cfg.heat_margin_K)
        terminated = bool(np.any(T > self._t_max))
        if terminated:
            reward -= cfg.overheat_cost * (self._end - k)
            self._end = k  # the episode is over
        truncated = (not terminated) and k >= self._end
        info = {"t_s": k * self._dt, "tip_error_mm": err_mm, "max_temperature_C": t_hot,
                "applied_W": applied.copy(),
                "guard_clipped": bool(cfg.safety_guard and guard.clipped.any())}
        return self._observation(), float(reward), terminated, truncated, info
