"""Typed scenarios: one closed-loop run described by a frozen value, and its one ``run()``.

A :class:`Scenario` says everything a closed-loop run depends on — the controller's model
and the plant's parameter sets, the controller kind, the trajectory and its options, the
payload, airflow, IMU, lead-in, cycles and seed — so that ``tcawrist track``, the
reproduction, sweeps and a Gymnasium environment build the same run the same way, and two
equal scenarios give equal results. It is picklable and holds no compiled objects: a
worker process builds the models from its own cache.

Rules applied here and nowhere else:

* **the payload rule** — from :data:`TWO_TCA_LOAD_KG` (150 g) on, two TCAs are mounted per
  side, as in the paper's 150 g tests (both on the model and on the plant), unless
  ``tcas_per_side`` says otherwise;
* **airflow** acts on the plant only (``wind_factor``): the controller is not told;
* **lead-in** — the run first holds the reference's initial pose for ``lead_in_s`` and the
  metrics cover the trajectory only (:class:`LeadIn`);
* **fans** — a parameter set with a ``[fan]`` section gives a plant with fan channels
  (docs/fans.md); its twin adds the twin's fan spread and airflow coupling
  (:func:`~tcawrist.params.twin_fan`), the guard is a
  :class:`~tcawrist.control.fan_guard.FanGuard`, and a controller that does not drive
  fans runs with them off (the passive baseline on the same plant).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from tcawrist.params import WristParams
from tcawrist.sim.sensors import ImuModel

__all__ = ["ControllerKind", "Start", "Scenario", "ScenarioResult", "LeadIn",
           "make_controller", "TWO_TCA_LOAD_KG", "twin_of"]

#: Payload from which two TCAs are mounted per side, as in the paper's 150 g tests (kg).
TWO_TCA_LOAD_KG = 0.15


class ControllerKind(StrEnum):
    """Which controller runs; every name says what it is."""

    PID_PAPER = "pid-paper"  #: the paper's per-TCA PID with its printed gains
    #: the same PID with a derivative filter, gains tuned on the nominal twin
    #: (scripts/tune_pid.py, presets/pid_tuned.json)
    PID_TUNED = "pid-tuned"
    NMPC_PAPER = "nmpc-paper"  #: the paper's NMPC: open-loop temperature estimate
    NMPC_EKF = "nmpc-ekf"  #: NMPC with the temperature EKF (conductance scale, pose offset)
    #: NMPC whose EKF also learns the thermal mass and predicts with what it learned
    NMPC_ADAPTIVE = "nmpc-adaptive"
    #: the paper's PID with the fan policy (fan on while the length error says "cool")
    PID_PAPER_FANS = "pid-paper-fans"
    PID_TUNED_FANS = "pid-tuned-fans"  #: the tuned PID with the same fan policy
    #: NMPC optimising heater powers and fan duties together (control/fan_nmpc.py)
    NMPC_FANS = "nmpc-fans"

    @property
    def drives_fans(self) -> bool:
        """Whether this controller commands fans (its name ends in ``-fans``)."""
        return self.value.endswith("-fans")

    @classmethod
    def parse(cls, text: str) -> ControllerKind:
        """A kind from its name or a short alias (``pid``, ``nmpc``: see :data:`ALIASES`)."""
        key = str(text).strip().lower()
        if key in ALIASES:
            return ALIASES[key]
        try:
            return cls(key)
        except ValueError:
            names = ", ".join([*(k.value for k in cls), *ALIASES])
            raise ValueError(f"controller: unknown {text!r} (known: {names})") from None

    @property
    def family(self) -> str:
        """``"pid"`` or ``"nmpc"``."""
        return self.value.split("-")[0]


#: Short names: ``pid`` is the paper's PID; ``nmpc`` the best NMPC we have.
ALIASES: dict[str, ControllerKind] = {"pid": ControllerKind.PID_PAPER,
                                      "nmpc": ControllerKind.NMPC_ADAPTIVE}


class Start(StrEnum):
    """Initial plant state."""

    SETTLED = "settled"  #: at rest at its own equilibrium, TCAs at ambient (a rig)
    STRAIGHT = "straight"  #: straight, TCAs at ambient


def twin_of(p: WristParams) -> WristParams:
    """The digital-twin plant of a parameter set: the same set plus the `twin` effects
    (and, with fans, the twin's fan spread and coupling: :func:`~tcawrist.params.twin_fan`)."""
    from tcawrist import params as tp

    fan = None if p.fan is None else tp.twin_fan(p.fan)
    return dataclasses.replace(p, name=f"{p.name}+twin", twin=tp.load("twin").twin, fan=fan)


def make_controller(kind: ControllerKind | str, model_params: WristParams,
                    dt: float = 0.1, guard_model_error: float = 0.0) -> Any:
    """The one controller factory: a controller of ``kind`` on the model of a parameter set.

    With ``guard_model_error`` > 0 an NMPC plans below the temperature the guard then
    allows (``NmpcConfig.guard_conductance_scale``). On a parameter set with fans, a kind that
    does not drive fans runs with them off (:class:`~tcawrist.control.fan_policy.HeatersOnly`);
    a kind that drives fans needs a ``[fan]`` section.
    """
    kind = ControllerKind.parse(kind) if not isinstance(kind, ControllerKind) else kind
    n_fans = 0 if model_params.fan is None else model_params.fan.count
    if kind.drives_fans and not n_fans:
        raise ValueError(f"controller '{kind.value}' drives fans: the parameter set "
                         f"'{model_params.name}' needs a [fan] section (docs/fans.md)")
    if n_fans and not kind.drives_fans:
        from tcawrist.control.fan_policy import HeatersOnly

        return HeatersOnly(_make(kind, model_params, dt, guard_model_error), n_fans)
    return _make(kind, model_params, dt, guard_model_error)


def _make(kind: ControllerKind, model_params: WristParams, dt: float,
          guard_model_error: float) -> Any:
    from tcawrist.model import WristModel

    model = WristModel(model_params)
    if kind.family == "pid":
        from tcawrist.control.pid import PidController, PidGains

        tuned = kind in (ControllerKind.PID_TUNED, ControllerKind.PID_TUNED_FANS)
        pid = PidController(model, PidGains.tuned() if tuned else PidGains(), dt=dt)
        if kind.drives_fans:
            from tcawrist.control.fan_policy import FanPid

            return FanPid(pid, model.n_fans)
        return pid
    if kind is ControllerKind.NMPC_FANS:
        from tcawrist.control.fan_guard import DEFAULT_FAN_CREDIT
        from tcawrist.control.fan_nmpc import FanNmpcConfig, FanNmpcController

        # plans inside FanGuard.for_model_error(params, dt, guard_model_error)
        return FanNmpcController(model, FanNmpcConfig(
            guard_conductance_scale=1.0 - guard_model_error,
            guard_credit=DEFAULT_FAN_CREDIT * (1.0 - guard_model_error)), dt=dt)
    from tcawrist.control.nmpc import NmpcController
    from tcawrist.control.nmpc_config import EstimatorKind, NmpcConfig

    est = {ControllerKind.NMPC_EKF: EstimatorKind.EKF,
           ControllerKind.NMPC_ADAPTIVE: EstimatorKind.ADAPTIVE}.get(kind, EstimatorKind.OPEN_LOOP)
    cfg = NmpcConfig(estimator=est, guard_conductance_scale=1.0 - guard_model_error)
    return NmpcController(model, cfg, dt=dt)


@dataclass(frozen=True)
class LeadIn:
    """A trajectory preceded by ``hold_s`` seconds at its initial pose."""

    inner: Any
    hold_s: float = 30.0

    @property
    def duration(self) -> float:
        """Hold plus the inner trajectory (s)."""
        return self.hold_s + self.inner.duration

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Reference at ``t`` (rad): the inner trajectory at ``max(t - hold_s, 0)``."""
        return self.inner.at(np.maximum(np.asarray(t, float) - self.hold_s, 0.0))


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run (see the module docstring).

    Attributes
    ----------
    model
        The controller's parameter set (nominal; the payload rule is applied).
    plant
        The plant's parameter set; ``None``: the twin of ``model`` (:func:`twin_of`).
    controller
        :class:`ControllerKind` (or its name).
    trajectory
        Reference name (:data:`tcawrist.control.references.TRAJECTORIES`).
    trajectory_options
        Options of the reference as ``(key, value)`` pairs (``radius_deg``, ``period_s``...).
    load_kg
        Payload on the end plate (kg), on model and plant.
    tcas_per_side
        TCA count per side; ``None``: 1, or 2 from :data:`TWO_TCA_LOAD_KG` on.
    wind_factor
        Airflow factor on the plant's conductance (the controller is not told).
    imu
        IMU error model of the plant.
    lead_in_s
        Hold of the initial pose before the trajectory (s); metrics start after it.
    cycles
        Repetitions of the trajectory (a ``cycles`` option of the reference).
    duration_s
        Run length after the lead-in (s); ``None``: the trajectory's.
    seed
        Seed of the IMU noise.
    dt_s
        Control period (s).
    method
        Plant integrator (``rk4`` or ``adaptive``).
    start
        Initial plant state (:class:`Start`).
    max_power_W
        The plant's per-channel power limit (W; e.g. a duty cap); ``None``: ``P_max``.
    guard_model_error
        Relative error of the model's conductance and thermal mass that the thermal guard
        must stay safe for (0: the nominal guard; 0.3: TCAs cooling up to 30 % worse;
        :meth:`~tcawrist.control.safety.ThermalGuard.for_model_error`). The NMPC then
        plans below the same temperature (``T_amb + (1 - e)(T_max - T_amb)``).
    """

    model: WristParams
    plant: WristParams | None = None
    controller: ControllerKind = ControllerKind.NMPC_EKF
    trajectory: str = "circle"
    trajectory_options: tuple[tuple[str, float], ...] = ()
    load_kg: float = 0.0
    tcas_per_side: int | None = None
    wind_factor: float = 1.0
    imu: ImuModel = field(default_factory=ImuModel)
    lead_in_s: float = 30.0
    cycles: float = 1.0
    duration_s: float | None = None
    seed: int = 0
    dt_s: float = 0.1
    method: str = "rk4"
    start: Start = Start.SETTLED
    max_power_W: float | None = None
    guard_model_error: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", ControllerKind.parse(self.controller)
                           if not isinstance(self.controller, ControllerKind)
                           else self.controller)
        object.__setattr__(self, "start", Start(self.start))
        object.__setattr__(self, "trajectory_options",
                           tuple((str(k), float(v)) for k, v in self.trajectory_options))
        for name in ("load_kg", "lead_in_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"Scenario.{name} must be finite and >= 0, got {v}")
        for name in ("wind_factor", "dt_s", "cycles"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Scenario.{name} must be finite and > 0, got {v}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ValueError(f"Scenario.duration_s must be > 0 s, got {self.duration_s}")
        if not 0 <= self.guard_model_error < 1:
            raise ValueError(f"Scenario.guard_model_error must be in [0, 1), got "
                             f"{self.guard_model_error}")
        if self.method not in ("rk4", "adaptive"):
            raise ValueError(f"Scenario.method must be rk4 or adaptive, got {self.method!r}")
        fm = None if self.model.fan is None else self.model.fan.count
        if self.plant is not None and fm != (None if self.plant.fan is None
                                             else self.plant.fan.count):
            raise ValueError(f"Scenario: model '{self.model.name}' and plant "
                             f"'{self.plant.name}' must have the same fans ([fan] placement), "
                             f"got {fm or 'none'} and "
                             f"{self.plant.fan.count if self.plant.fan else 'none'}")
        if self.controller.drives_fans and fm is None:
            raise ValueError(f"Scenario: controller '{self.controller.value}' drives fans; "
                             f"model '{self.model.name}' has no [fan] section")

    # ------------------------------------------------------------------ derived
    def with_options(self, **changes: Any) -> Scenario:
        """A copy with fields replaced."""
        return dataclasses.replace(self, **changes)

    @property
    def count_per_side(self) -> int:
        """TCAs per side after the payload rule."""
        if self.tcas_per_side is not None:
            return int(self.tcas_per_side)
        return 2 if self.load_kg >= TWO_TCA_LOAD_KG - 1e-12 else 1

    def model_params(self) -> WristParams:
        """The controller's parameter set with payload and TCA count."""
        return self.model.replace(mass={"payload_kg": self.load_kg},
                                  tca={"count_per_side": self.count_per_side})

    def plant_params(self) -> WristParams:
        """The plant's parameter set with payload, TCA count and airflow."""
        base = twin_of(self.model) if self.plant is None else self.plant
        p = base.replace(mass={"payload_kg": self.load_kg},
                         tca={"count_per_side": self.count_per_side})
        if self.wind_factor != 1.0:
            p = p.replace(environment={"wind_factor": p.environment.wind_factor
                                       * self.wind_factor})
        return p

    def reference(self) -> LeadIn:
        """The reference with its lead-in."""
        from tcawrist.control.references import make_reference

        opts = dict(self.trajectory_options)
        if self.cycles != 1.0:
            opts["cycles"] = self.cycles
        return LeadIn(make_reference(self.trajectory, **opts), self.lead_in_s)

    @property
    def run_duration_s(self) -> float:
        """Lead-in plus the trajectory (or ``duration_s``)."""
        ref = self.reference()
        return self.lead_in_s + (ref.inner.duration if self.duration_s is None
                                 else self.duration_s)

    def build(self) -> tuple[Any, Any, LeadIn, np.ndarray]:
        """``(controller, plant, reference, x0)`` of this run, ready for the loop."""
        from tcawrist.model import WristModel
        from tcawrist.model.statics import settled_rest_state
        from tcawrist.sim.plant import SimulatedPlant

        plant_model = WristModel(self.plant_params())
        plant = SimulatedPlant(plant_model, dt=self.dt_s, method=self.method, imu=self.imu,
                               seed=self.seed, max_power_W=self.max_power_W)
        ctrl = make_controller(self.controller, self.model_params(), self.dt_s,
                               self.guard_model_error)
        x0 = (settled_rest_state(plant_model) if self.start is Start.SETTLED
              else plant_model.rest_state())
        return ctrl, plant, self.reference(), x0

    def run(self, observers: Sequence[Any] = (),
            on_progress: Callable[[float, float], None] | None = None) -> ScenarioResult:
        """Run the closed loop (:func:`tcawrist.control.loop.run_closed_loop`)."""
        from tcawrist.control.loop import run_closed_loop
        from tcawrist.control.safety import ThermalGuard

        t0 = time.perf_counter()
        ctrl, plant, ref, x0 = self.build()
        if self.model.fan is not None:
            from tcawrist.control.fan_guard import FanGuard

            guard: Any = FanGuard.for_model_error(self.model_params(), self.dt_s,
                                                  self.guard_model_error)
        else:
            guard = ThermalGuard.for_model_error(self.model_params(), self.dt_s,
                                                 self.guard_model_error)
        res = run_closed_loop(ctrl, plant, ref, self.run_duration_s, x0=x0, guard=guard,
                              observers=observers, on_progress=on_progress,
                              meta=self.describe())
        return ScenarioResult(self, res, time.perf_counter() - t0)

    def describe(self) -> dict[str, Any]:
        """What runs, in words: controller variant, its model and estimator, the plant."""
        est = {"pid-paper": "none (PID on measured lengths, the paper's gains)",
               "pid-tuned": "none (PID on measured lengths, tuned gains, filtered D)",
               "nmpc-paper": "open-loop thermal model (the paper's)",
               "nmpc-ekf": "EKF of temperatures, conductance scale and pose offset",
               "nmpc-adaptive": "adaptive EKF: temperatures, conductance and thermal-mass "
                                "scales, pose offset; the prediction model follows them",
               "pid-paper-fans": "none (PID on measured lengths, the paper's gains; fan of a "
                                 "TCA on while its length error says cool)",
               "pid-tuned-fans": "none (PID on measured lengths, tuned gains; fan of a TCA on "
                                 "while its length error says cool)",
               "nmpc-fans": "adaptive EKF fed the fan duties; heater powers and fan duties "
                            "optimised together"}
        return {"controller": self.controller.value,
                "estimator": est[self.controller.value],
                "model_params": self.model.name,
                "plant_params": (self.plant.name if self.plant is not None
                                 else f"{self.model.name}+twin"),
                "trajectory": self.trajectory,
                "trajectory_options": dict(self.trajectory_options),
                "load_kg": self.load_kg, "tcas_per_side": self.count_per_side,
                "wind_factor": self.wind_factor, "imu_noise_deg": self.imu.noise_deg,
                "guard_model_error": self.guard_model_error,
                "fans": (self.model.fan.placement.value if self.model.fan is not None
                         else "none"),
                "metrics_from_s": self.lead_in_s, "seed": self.seed}


@dataclass
class ScenarioResult:
    """A scenario, its closed-loop log and the wall time it took (s)."""

    scenario: Scenario
    result: Any
    wall_s: float

    @property
    def metrics(self) -> Any:
        """Tracking metrics after the lead-in."""
        return self.result.metrics_from(self.scenario.lead_in_s)

    def row(self) -> dict[str, float | int | str]:
        """Flat, JSON-ready metrics of the run (degrees, °C, s)."""
        r = self.result
        m = self.metrics.to_dict(degrees=True)
        plant = self.scenario.plant_params()
        n_fans = int(getattr(r, "n_fans", 0))
        T_true = r.x[:, 4:4 + r.u.shape[1] - n_fans]
        t_max = plant.supply.max_temperature_C
        periods = r.solve_time_s[:-1] if len(r.t) > 1 else r.solve_time_s
        out: dict[str, float | int | str] = dict(m)
        out.update({
            "max_true_temperature_C": float(np.nanmax(T_true)),
            "t_max_violations": int(np.sum(np.nanmax(T_true, axis=1) > t_max + 1e-9)),
            "guard_clips": int(r.guard_clips),
            "fallbacks": int(r.fallbacks),
            "events": len(r.events),
            "solve_ms_median": float(np.median(periods) * 1e3),
            "solve_ms_p99": float(np.percentile(periods, 99) * 1e3),
            "wall_s": float(self.wall_s),
            "stop_reason": r.stop_reason,
        })
        if n_fans:
            out.update(self.energy())
        return out

    def energy(self, t_from: float | None = None) -> dict[str, float]:
        """Heater and fan electrical energy (J) from ``t_from`` (default: the end of the
        lead-in) to the end, and the mean fan duty over it."""
        r = self.result
        t0 = self.scenario.lead_in_s if t_from is None else float(t_from)
        keep = (r.t[:-1] >= t0 - 1e-9)
        dt = float(r.t[1] - r.t[0]) if len(r.t) > 1 else 0.0
        n_fans = int(getattr(r, "n_fans", 0))
        heat = r.u[:-1, :r.u.shape[1] - n_fans][keep]
        out = {"heater_energy_J": float(np.sum(heat) * dt)}
        fan = self.scenario.plant_params().fan
        if n_fans and fan is not None:
            duty = r.u[:-1, r.u.shape[1] - n_fans:][keep]
            out["fan_energy_J"] = float(np.sum(fan.power_W * duty ** 3) * dt)
            out["mean_fan_duty"] = float(np.mean(duty)) if duty.size else 0.0
        return out
