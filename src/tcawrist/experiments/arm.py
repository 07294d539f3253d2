"""Arm experiments: typed runs of the arm (PID vs NMPC) and the report's arm section.

* :class:`ArmScenario` is one run: the controller's arm, the plant's arm (default its
  digital twin, :func:`arm_twin`), a :class:`ArmController`, a named tip trajectory
  (:data:`~tcawrist.control.arm_references.ARM_TRAJECTORIES`), lead-in, IMU, seed.
  :meth:`ArmScenario.run` builds everything and runs the one closed loop.
* :func:`arm_twin` gives every module the wrist twin's kind of unmodelled effects
  (per-TCA spreads of stiffness, thermal force, conductance and thermal mass, joint
  friction, convection growing with temperature), with the spreads permuted from module
  to module so that no two are alike; :func:`perturbed_arms` adds a tip payload, weaker
  cooling and stiffer TCAs to it.
* :func:`arm_report` runs PID (paper's and tuned) against the NMPC on the paper's square
  and circle and on a faster circle, on the twin and the perturbed arms, and returns
  typed rows; :func:`format_arm_report` turns them into markdown (pure).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from tcawrist.arm_params import ArmParams, ModuleParams, load_arm
from tcawrist.sim.sensors import ImuModel

__all__ = ["ArmController", "ArmScenario", "ArmRun", "arm_twin", "perturbed_arms",
           "ArmReportRow", "ArmReport", "arm_report", "format_arm_report", "REPORT_CASES"]

#: The wrist twin's spreads (presets/twin.toml), permuted per module by :func:`arm_twin`.
_SPREADS = {"stiffness_scale": (1.01, 0.99, 1.0), "thermal_force_scale": (0.97, 1.03, 0.99),
            "conductance_scale": (1.05, 0.96, 1.0), "thermal_mass_scale": (1.03, 0.97, 1.0)}


class ArmController(StrEnum):
    """Controllers of the arm."""

    PID_PAPER = "pid-paper"  #: the paper's PID per module (Kp 48, Ki 0.05, Kd 7.2)
    PID_TUNED = "pid-tuned"  #: the wrist's tuned PID per module (PidGains.tuned())
    NMPC = "nmpc"  #: whole-arm NMPC with the temperature EKF
    NMPC_OPEN_LOOP = "nmpc-open-loop"  #: whole-arm NMPC with open-loop temperatures

    @classmethod
    def parse(cls, text: str) -> ArmController:
        """From a CLI string (``pid`` is ``pid-paper``)."""
        t = text.strip().lower()
        t = {"pid": "pid-paper"}.get(t, t)
        try:
            return cls(t)
        except ValueError:
            raise ValueError(f"expected one of {', '.join(c.value for c in cls)}, got "
                             f"{text!r}") from None


def arm_twin(arm: ArmParams, joint_friction_N_m: float = 2e-4,  # noqa: N803
             convection_per_K: float = 0.002) -> ArmParams:
    """The arm's digital twin: each module with the wrist twin's kind of effects.

    Module ``i`` gets the spreads of ``presets/twin.toml`` rotated by ``i`` TCAs, a joint
    friction (default 0.2 mN m: the twin's 2 mN m scaled to the mini module's smaller
    torques) and convection growing by ``convection_per_K`` per kelvin.
    """
    mods: list[ModuleParams] = []
    for i, m in enumerate(arm.modules):
        tw = {k: tuple(np.roll(v, i).tolist()) for k, v in _SPREADS.items()}
        tw.update({"joint_friction_N_m": joint_friction_N_m,
                   "convection_per_K": convection_per_K})
        mods.append(dataclasses.replace(m, wrist=m.wrist.replace(twin=tw)))
    return dataclasses.replace(arm.with_modules(mods), name=f"{arm.name}-twin")


def _scaled(arm: ArmParams, name: str, **tca: float) -> ArmParams:
    mods = [dataclasses.replace(m, wrist=m.wrist.replace(tca={
        k: getattr(m.wrist.tca, k) * v for k, v in tca.items()})) for m in arm.modules]
    return dataclasses.replace(arm.with_modules(mods), name=name)


def perturbed_arms(arm: ArmParams) -> dict[str, ArmParams]:
    """The twin and a few perturbed twins, by label (plants only; the model is ``arm``)."""
    twin = arm_twin(arm)
    return {
        "twin": twin,
        "twin + 20 g tip payload": dataclasses.replace(
            twin.with_payload(twin.payload_kg + 0.02), name=f"{twin.name}+20g"),
        "twin, cooling -20 %": _scaled(twin, f"{twin.name}-cool20",
                                       conductance_W_per_K=0.8),
        "twin, TCAs +10 % stiffer": _scaled(twin, f"{twin.name}-stiff10",
                                            stiffness_N_per_m=1.1),
    }


@dataclass(frozen=True)
class ArmRun:
    """A finished arm run.

    Attributes
    ----------
    result
        The loop's :class:`~tcawrist.control.loop.ClosedLoopResult`.
    metrics
        :class:`~tcawrist.control.arm_metrics.ArmMetrics` after the lead-in.
    reference
        The :class:`~tcawrist.control.arm_references.TaskReference`.
    wall_s
        Wall time (s).
    reach
        Static reach of the reference on the plant.
    """

    result: Any
    metrics: Any
    reference: Any
    wall_s: float
    reach: Any


@dataclass(frozen=True)
class ArmScenario:
    """One arm run (see the module docstring).

    Attributes
    ----------
    model
        The controller's arm.
    plant
        The plant's arm; None: :func:`arm_twin` of ``model``.
    controller
        :class:`ArmController`.
    trajectory
        Name in :data:`~tcawrist.control.arm_references.ARM_TRAJECTORIES`.
    trajectory_options
        Overrides of the path's fields (``radius_mm``, ``period_s``, ...).
    lead_in_s
        Hold the start point first (s); excluded from the metrics.
    cycles
        Laps of the path.
    imu
        IMU model of every module.
    seed
        IMU noise seed.
    dt_s
        Control period (s).
    """

    model: ArmParams = field(default_factory=lambda: load_arm("arm3"))
    plant: ArmParams | None = None
    controller: ArmController = ArmController.NMPC
    trajectory: str = "square"
    trajectory_options: tuple[tuple[str, float], ...] = ()
    lead_in_s: float = 20.0
    cycles: float = 1.0
    imu: ImuModel = field(default_factory=ImuModel)
    seed: int = 0
    dt_s: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", ArmController(self.controller))
        if self.plant is not None and self.plant.n_modules != self.model.n_modules:
            raise ValueError(f"the plant has {self.plant.n_modules} modules, the model "
                             f"{self.model.n_modules}")

    def plant_params(self) -> ArmParams:
        """The plant's arm."""
        return arm_twin(self.model) if self.plant is None else self.plant

    def reference(self) -> Any:
        """The task reference."""
        from tcawrist.control.arm_references import make_arm_reference

        return make_arm_reference(self.trajectory, self.model, lead_in_s=self.lead_in_s,
                                  cycles=self.cycles, **dict(self.trajectory_options))

    def make_controller(self, model: Any) -> Any:
        """The controller of :attr:`controller` on the model ``model`` (ArmModel)."""
        from tcawrist.control.arm_nmpc import ArmNmpc, ArmNmpcConfig
        from tcawrist.control.arm_pid import ArmPid
        from tcawrist.control.pid import PidGains

        c = self.controller
        if c is ArmController.PID_PAPER:
            return ArmPid(self.model, PidGains(), self.dt_s)
        if c is ArmController.PID_TUNED:
            return ArmPid(self.model, PidGains.tuned(), self.dt_s)
        est = "ekf" if c is ArmController.NMPC else "open_loop"
        return ArmNmpc(model, ArmNmpcConfig(estimator=est), self.dt_s)

    def run(self, on_progress: Callable[[float, float], None] | None = None,
            observers: Sequence[Any] = ()) -> ArmRun:
        """Run the closed loop; the plant starts settled at its own rest pose."""
        from tcawrist.control.arm_metrics import arm_metrics
        from tcawrist.control.arm_references import reach_check
        from tcawrist.control.arm_safety import ArmThermalGuard
        from tcawrist.control.loop import run_closed_loop
        from tcawrist.model.arm import ArmModel
        from tcawrist.sim.arm_plant import ArmPlant

        model = ArmModel(self.model)
        pmodel = ArmModel(self.plant_params())
        ref = self.reference()
        reach = reach_check(pmodel, ref)
        ctl = self.make_controller(model)
        plant = ArmPlant(pmodel, self.dt_s, imu=self.imu, seed=self.seed)
        x0 = plant.settled_state()
        t0 = time.perf_counter()
        res = run_closed_loop(ctl, plant, ref, ref.duration,
                              guard=ArmThermalGuard(self.model, self.dt_s), x0=x0,
                              on_progress=on_progress, observers=observers,
                              meta={"controller": self.controller.value,
                                    "arm_model": self.model.name,
                                    "arm_plant": self.plant_params().name,
                                    "trajectory": self.trajectory,
                                    "metrics_from_s": self.lead_in_s})
        wall = time.perf_counter() - t0
        return ArmRun(res, arm_metrics(res, model, self.lead_in_s), ref, wall, reach)


#: The report's trajectories: the paper's two and a faster circle.
REPORT_CASES = ("square", "circle", "circle-fast")
_REPORT_CONTROLLERS = (ArmController.PID_PAPER, ArmController.PID_TUNED, ArmController.NMPC)


@dataclass(frozen=True)
class ArmReportRow:
    """One run of the report.

    Attributes
    ----------
    plant, trajectory, controller
        Labels.
    tip_rmse_mm, tip_me_mm
        Tip top-view error after the lead-in (mm).
    theta_rmse_deg
        Per-module bend RMSE (°).
    max_temperature_C
        Hottest true TCA temperature (°C).
    solve_median_ms, solve_p99_ms
        Controller time per call (ms).
    fallbacks
        NMPC fallbacks.
    """

    plant: str
    trajectory: str
    controller: str
    tip_rmse_mm: float
    tip_me_mm: float
    theta_rmse_deg: tuple[float, ...]
    max_temperature_C: float  # noqa: N815
    solve_median_ms: float
    solve_p99_ms: float
    fallbacks: int


@dataclass(frozen=True)
class ArmReport:
    """Rows of :func:`arm_report` and its settings."""

    rows: tuple[ArmReportRow, ...]
    model: str
    lead_in_s: float
    quick: bool


def _row(plant: str, sc: ArmScenario, run: ArmRun) -> ArmReportRow:
    res, m = run.result, run.metrics
    n = sc.model.n_modules
    st = res.solve_time_s[:-1] * 1e3
    return ArmReportRow(plant, sc.trajectory, sc.controller.value, m.tip_rmse_mm, m.tip_me_mm,
                        tuple(float(np.degrees(x.theta_rmse)) for x in m.modules),
                        float(np.max(res.x[:, 4 * n:])), float(np.median(st)),
                        float(np.percentile(st, 99)), int(res.fallbacks))


def arm_report(model: ArmParams | None = None, *, quick: bool = False,
               plants: Sequence[str] | None = None, trajectories: Sequence[str] = REPORT_CASES,
               controllers: Sequence[ArmController] = _REPORT_CONTROLLERS,
               on_run: Callable[[str], None] | None = None) -> ArmReport:
    """PID vs NMPC on the arm's twin and perturbed twins (the reproduction's arm section).

    Parameters
    ----------
    model
        The controllers' arm (default ``arm3``).
    quick
        Only the twin, and every path at a third of its period (a smoke test, ~1 min).
    plants
        Labels of :func:`perturbed_arms` to run (default: all; the twin only when quick).
    trajectories, controllers
        What to run.
    on_run
        Called with a description before each run (progress).
    """
    model = model or load_arm("arm3")
    arms = perturbed_arms(model)
    labels = list(plants) if plants is not None else (["twin"] if quick else list(arms))
    rows: list[ArmReportRow] = []
    lead = 10.0 if quick else 20.0
    for label in labels:
        for traj in trajectories:
            opts: tuple[tuple[str, float], ...] = ()
            if quick:
                from tcawrist.control.arm_references import ARM_TRAJECTORIES

                opts = (("period_s", ARM_TRAJECTORIES[traj][1]["period_s"] / 3),)
            for c in controllers:
                sc = ArmScenario(model=model, plant=arms[label], controller=c,
                                 trajectory=traj, trajectory_options=opts, lead_in_s=lead)
                if on_run is not None:
                    on_run(f"{label}: {traj}, {c.value}")
                rows.append(_row(label, sc, sc.run()))
    return ArmReport(tuple(rows), model.name, lead, quick)


def format_arm_report(report: ArmReport) -> str:
    """Markdown tables of an :class:`ArmReport` (pure)."""
    out = [f"### The arm ({report.model}): PID per module against the whole-arm NMPC",
           "",
           f"Tip error in the top view after a {report.lead_in_s:g} s lead-in (mm); bend "
           "RMSE per module from the mount (°); hottest TCA (°C); controller time per call "
           "(median / p99, ms)." + (" Quick run: periods divided by 3." if report.quick
                                     else ""), ""]
    plants = list(dict.fromkeys(r.plant for r in report.rows))
    for plant in plants:
        out += [f"**Plant: {plant}**", "",
                "| trajectory | controller | tip RMSE (mm) | tip ME (mm) | θ RMSE per module "
                "(°) | T max (°C) | time (ms) | fallbacks |",
                "|---|---|---|---|---|---|---|---|"]
        for r in report.rows:
            if r.plant != plant:
                continue
            th = ", ".join(f"{v:.2f}" for v in r.theta_rmse_deg)
            out.append(f"| {r.trajectory} | {r.controller} | {r.tip_rmse_mm:.2f} | "
                       f"{r.tip_me_mm:.2f} | {th} | {r.max_temperature_C:.1f} | "
                       f"{r.solve_median_ms:.2f} / {r.solve_p99_ms:.2f} | {r.fallbacks} |")
        out.append("")
    return "\n".join(out)
