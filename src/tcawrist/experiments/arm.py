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
* :func:`scale_modules` multiplies fields of every module's parameter set (the one way a
  perturbed arm is made, by the report and by ``tcawrist sweep``); :func:`random_arms`
  draws the report's seeded perturbed arms, the same plants as the arm sweep of
  ``examples/sweeps/arm_perturbed.toml``.
* :func:`arm_report` runs PID (paper's and tuned) against the NMPC on the paper's square
  and circle and on a faster circle, on the twin and the perturbed arms, and a small
  seeded sweep of perturbed arms on the square (:class:`ArmSweep`); it returns typed rows;
  :func:`format_arm_report` turns them into markdown (pure).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from tcawrist.arm_params import ArmParams, ModuleParams, ParameterError, load_arm
from tcawrist.sim.sensors import ImuModel

__all__ = ["ArmController", "ArmScenario", "ArmRun", "arm_twin", "perturbed_arms",
           "default_arm", "scale_modules", "ArmDraw", "random_arms", "sweep_rng",
           "ArmReportRow", "ArmReport", "ArmSweep", "ArmSweepRow", "arm_sweep", "arm_report",
           "format_arm_report", "REPORT_CASES", "SWEEP_PARAMETERS", "SWEEP_SETTINGS"]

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


def default_arm(n_modules: int = 3) -> ArmParams:
    """The arm of a module count: ``arm3`` for three; else N ``mini`` modules hanging.

    Module ``i`` (from the mount) gets ``min(3, N - i + 1)`` TCAs per side (the mount
    module carries the most, docs/arm.md) and the masses of ``arm3``'s modules.

    Raises
    ------
    ValueError
        ``n_modules`` outside 1..12.
    """
    from tcawrist.arm_params import MAX_MODULES, uniform_arm

    if isinstance(n_modules, bool) or not isinstance(n_modules, int) or not (
            1 <= n_modules <= MAX_MODULES):
        raise ValueError(f"modules: must be an integer in 1..{MAX_MODULES}, got {n_modules!r}")
    base = load_arm("arm3")
    if n_modules == 3:
        return base
    m0 = base.modules[0]
    a = uniform_arm(n_modules, "mini", counts=[min(3, n_modules - i) for i in range(n_modules)],
                    mounting=base.mounting, base_mass_kg=m0.base_mass_kg,
                    mounted_mass_kg=m0.mounted_mass_kg, tca_mass_kg=m0.tca_mass_kg,
                    name=f"arm{n_modules}")
    return dataclasses.replace(a, description=f"{n_modules} mini modules hanging")


def scale_modules(arm: ArmParams, factors: Sequence[Mapping[str, Any]],
                  name: str | None = None) -> ArmParams:
    """A copy of ``arm`` with fields of each module's parameter set multiplied.

    Parameters
    ----------
    arm
        The arm.
    factors
        One mapping per module (base to tip): ``"section.field"`` (SI, e.g.
        ``"tca.stiffness_N_per_m"``) to a factor, or for a per-TCA field (the ``twin``
        scales, e.g. ``"twin.stiffness_scale"``) to three factors. An empty mapping leaves
        the module as it is.
    name
        Name of the copy (default: the arm's).

    Raises
    ------
    ValueError
        Not one mapping per module, an unknown field, or a factor count that does not
        match the field.
    tcawrist.params.ParameterError
        A scaled value outside its range (every section's checks are re-run).
    """
    if len(factors) != arm.n_modules:
        raise ValueError(f"scale_modules: need {arm.n_modules} mappings (one per module), got "
                         f"{len(factors)}")
    mods = []
    for i, (m, fac) in enumerate(zip(arm.modules, factors, strict=True), start=1):
        w = m.wrist
        for key, f in fac.items():
            section, _, fname = key.partition(".")
            sec = getattr(w, section, None)
            if sec is None or not dataclasses.is_dataclass(sec) or not hasattr(sec, fname):
                raise ValueError(f"scale_modules: module {i}: unknown field {key!r}")
            cur = getattr(sec, fname)
            if isinstance(cur, tuple):
                fs = tuple(float(x) for x in f) if isinstance(f, Sequence) else ()
                if len(fs) != len(cur):
                    raise ValueError(f"scale_modules: module {i}: {key} needs {len(cur)} "
                                     f"factors, got {f!r}")
                new: Any = tuple(c * x for c, x in zip(cur, fs, strict=True))
            else:
                if isinstance(f, Sequence):
                    raise ValueError(f"scale_modules: module {i}: {key} is one number; give "
                                     f"one factor, got {f!r}")
                new = cur * float(f)
            try:
                w = w.replace(**{section: {fname: new}})
            except ParameterError as exc:
                raise ParameterError(f"module[{i}].{exc}") from None
        if fac:
            _check_sections(w, f"module[{i}].")
        mods.append(dataclasses.replace(m, wrist=w))
    out = arm.with_modules(mods)
    return out if name is None else dataclasses.replace(out, name=name)


def _check_sections(w: Any, prefix: str) -> None:
    """Re-run every field check of a parameter set (``replace`` does not)."""
    from tcawrist import params as tp

    for sec in tp._SECTIONS:  # noqa: SLF001 - the section registry
        obj = getattr(w, sec)
        for f in dataclasses.fields(obj):
            check = f.metadata.get("check")
            reason = check(getattr(obj, f.name)) if check else None
            if reason:
                raise tp.ParameterError(f"{prefix}{sec}.{f.name}: {reason}, got "
                                        f"{getattr(obj, f.name)!r}")


def _scaled(arm: ArmParams, name: str, **tca: float) -> ArmParams:
    fac = {f"tca.{k}": v for k, v in tca.items()}
    return scale_modules(arm, [fac] * arm.n_modules, name)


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


#: The report sweep's parameters: short name (the sweep's ``[errors.<name>]``) -> field.
SWEEP_PARAMETERS: dict[str, str] = {"k": "tca.stiffness_N_per_m",
                                    "c": "tca.thermal_force_N_per_K",
                                    "lambda": "tca.conductance_W_per_K",
                                    "C_th": "tca.thermal_mass_J_per_K"}


def sweep_rng(seed: int, column: str) -> np.random.Generator:
    """The generator of one random column of a study: ``SeedSequence([seed, hash(column)])``.

    The convention of ``tcawrist sweep`` (:func:`tcawrist.sweep.cases.column_rng`, which
    calls this): the key is the first 8 bytes of the column name's SHA-256, little-endian.
    """
    key = int.from_bytes(hashlib.sha256(column.encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([seed, key]))


@dataclass(frozen=True)
class ArmDraw:
    """One seeded perturbed arm of :func:`random_arms`.

    Attributes
    ----------
    sample
        Index of the draw.
    plant
        The plant's arm.
    errors
        ``(column, e)``: relative errors ``rel.<parameter>.m<i>`` per module (factor
        ``1 + e``), as the sweep's columns.
    extra_payload_kg
        Tip payload added on the plant only (the controllers are not told).
    """

    sample: int
    plant: ArmParams
    errors: tuple[tuple[str, float], ...]
    extra_payload_kg: float


def random_arms(model: ArmParams, samples: int, seed: int = 13, spread: float = 0.2,
                payload_kg: tuple[float, float] = (0.0, 0.02),
                parameters: Sequence[str] = tuple(SWEEP_PARAMETERS)) -> tuple[ArmDraw, ...]:
    """Seeded perturbed twins of an arm (the report's small sweep).

    Each module's ``k``, ``c``, ``lambda`` and ``C_th`` (common to its three TCAs) is
    multiplied by ``1 + e``, ``e`` uniform in ``[-spread, spread]``, independently per
    module and parameter, on :func:`arm_twin` of ``model``; a tip payload uniform in
    ``payload_kg`` is added on the plant. The draws follow ``tcawrist sweep``'s convention
    (one generator per column, :func:`sweep_rng`; ``samples`` rows of ``N`` draws), so the
    arm sweep with ``study.seed = seed``, ``[errors.<p>] dist = "uniform", low = -spread,
    high = spread`` (per module) and ``[random.extra_payload_kg]`` uniform in ``payload_kg``
    runs the same plants (``examples/sweeps/arm_perturbed.toml``; test).

    Raises
    ------
    ValueError
        ``samples < 1``, a spread outside ``[0, 1)``, a bad payload range or an unknown
        parameter.
    """
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"random_arms: samples must be an integer >= 1, got {samples!r}")
    if not 0.0 <= spread < 1.0:
        raise ValueError(f"random_arms: spread must be in [0, 1), got {spread!r}")
    lo, hi = (float(x) for x in payload_kg)
    if not 0.0 <= lo <= hi:
        raise ValueError(f"random_arms: payload_kg must be 0 <= low <= high, got {payload_kg}")
    bad = [p for p in parameters if p not in SWEEP_PARAMETERS]
    if bad:
        raise ValueError(f"random_arms: unknown parameter {bad[0]!r} (known: "
                         f"{', '.join(SWEEP_PARAMETERS)})")
    twin = arm_twin(model)
    n = model.n_modules
    a, b = -float(spread), float(spread)  # as the sweep's uniform: a + (b - a) U
    errs = {p: a + (b - a) * sweep_rng(seed, f"rel.{p}").random((samples, n))
            for p in parameters}
    pay = lo + (hi - lo) * sweep_rng(seed, "extra_payload_kg").random(samples)
    out = []
    for j in range(samples):
        fac = [{SWEEP_PARAMETERS[p]: 1.0 + float(errs[p][j, i]) for p in parameters}
               for i in range(n)]
        plant = scale_modules(twin, fac)
        plant = dataclasses.replace(plant.with_payload(twin.payload_kg + float(pay[j])),
                                    name=f"{twin.name}#{j}")
        cols = tuple((f"rel.{p}.m{i + 1}", float(errs[p][j, i]))
                     for p in parameters for i in range(n))
        out.append(ArmDraw(j, plant, cols, float(pay[j])))
    return tuple(out)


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
    scenario
        The scenario that ran (None when built by hand).
    """

    result: Any
    metrics: Any
    reference: Any
    wall_s: float
    reach: Any
    scenario: ArmScenario | None = None

    def row(self) -> dict[str, float | int | str | bool]:
        """Flat, JSON-ready metrics of the run (a sweep's row; mm, degrees, °C, ms, s).

        ``tip_*_mm`` (top view; ``tip3d_*`` in 3-D), ``m<i>.theta_rmse_deg``,
        ``m<i>.theta_me_deg``, ``m<i>.phi_rmse_deg``, ``m<i>.phi_me_deg`` per module ``i``
        from the mount, the hottest true TCA, the periods past the plant's ``T_max``, guard
        clips, fallbacks, loop events, controller time per call (median, p99), wall time,
        stop reason and the reference's static reach.
        """
        res, m = self.result, self.metrics
        n = len(m.modules)
        T_true = res.x[:, 4 * n:4 * n + res.u.shape[1]]
        plant = self.scenario.plant_params() if self.scenario is not None else None
        t_max = (min(mod.wrist.supply.max_temperature_C for mod in plant.modules)
                 if plant is not None else math.inf)
        periods = res.solve_time_s[:-1] if len(res.t) > 1 else res.solve_time_s
        out: dict[str, float | int | str | bool] = {
            "tip_rmse_mm": m.tip_rmse_mm, "tip_me_mm": m.tip_me_mm,
            "tip_mae_mm": m.tip_mae_mm, "tip3d_rmse_mm": m.tip3d_rmse_mm,
            "tip3d_me_mm": m.tip3d_me_mm}
        for i, mod in enumerate(m.modules, start=1):
            for key in ("theta_rmse", "theta_me", "phi_rmse", "phi_me"):
                out[f"m{i}.{key}_deg"] = math.degrees(getattr(mod, key))
        out.update({
            "max_true_temperature_C": float(np.nanmax(T_true)),
            "t_max_violations": int(np.sum(np.nanmax(T_true, axis=1) > t_max + 1e-9)),
            "guard_clips": int(res.guard_clips),
            "fallbacks": int(res.fallbacks),
            "events": len(res.events),
            "solve_ms_median": float(np.median(periods) * 1e3),
            "solve_ms_p99": float(np.percentile(periods, 99) * 1e3),
            "wall_s": float(self.wall_s),
            "stop_reason": res.stop_reason,
            "reach_ok": bool(self.reach.ok),
            "reach_temperature_C": float(self.reach.worst_temperature_C),
        })
        return out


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
    guard_model_error
        The thermal guard stays safe for TCAs whose conductance and thermal mass are up to
        this fraction below the model's (as the wrist's ``ThermalGuard.for_model_error``);
        0: the guard bounds the model itself.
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
    guard_model_error: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", ArmController(self.controller))
        if not 0.0 <= self.guard_model_error < 1.0:
            raise ValueError(f"guard_model_error: must be in [0, 1), got "
                             f"{self.guard_model_error!r}")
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
        e = self.guard_model_error
        t0 = time.perf_counter()
        res = run_closed_loop(ctl, plant, ref, ref.duration,
                              guard=ArmThermalGuard(self.model, self.dt_s,
                                                    conductance_scale=1.0 - e,
                                                    thermal_mass_scale=1.0 - e), x0=x0,
                              on_progress=on_progress, observers=observers,
                              meta={"controller": self.controller.value,
                                    "arm_model": self.model.name,
                                    "arm_plant": self.plant_params().name,
                                    "trajectory": self.trajectory,
                                    "metrics_from_s": self.lead_in_s})
        wall = time.perf_counter() - t0
        return ArmRun(res, arm_metrics(res, model, self.lead_in_s), ref, wall, reach, self)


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
class ArmSweepRow:
    """One run of the report's perturbed-arm sweep.

    Attributes
    ----------
    sample
        The draw (:attr:`ArmDraw.sample`).
    controller
        Controller.
    tip_rmse_mm, tip_me_mm
        Tip top-view error after the lead-in (mm).
    max_true_temperature_C
        Hottest true TCA temperature (°C).
    t_max_violations
        Periods with a true TCA above the plant's ``T_max``.
    fallbacks
        NMPC fallbacks.
    extra_payload_kg
        The draw's unmodelled tip payload (kg).
    errors
        The draw's relative errors ``(rel.<parameter>.m<i>, e)``.
    """

    sample: int
    controller: str
    tip_rmse_mm: float
    tip_me_mm: float
    max_true_temperature_C: float  # noqa: N815
    t_max_violations: int
    fallbacks: int
    extra_payload_kg: float
    errors: tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class ArmSweep:
    """The report's small seeded sweep of perturbed arms (:func:`random_arms`).

    Attributes
    ----------
    rows
        One per draw and controller, draw-major.
    samples, seed, spread, payload_kg
        The draws: ``samples`` arms, each module's k, c, λ, C_th within ``± spread``,
        an unmodelled tip payload uniform in ``payload_kg`` (kg), from ``seed``.
    trajectory, period_s, lead_in_s
        The path, its period (s) and the lead-in the metrics exclude (s).
    guard_model_error
        Model error the thermal guard of every run is safe for.
    """

    rows: tuple[ArmSweepRow, ...]
    samples: int
    seed: int
    spread: float
    payload_kg: tuple[float, float]
    trajectory: str
    period_s: float
    lead_in_s: float
    guard_model_error: float

    @property
    def controllers(self) -> tuple[str, ...]:
        """Controllers, in run order."""
        return tuple(dict.fromkeys(r.controller for r in self.rows))

    def tip_rmse(self, controller: str) -> np.ndarray:
        """Tip RMSE (mm) of ``controller`` per draw, in draw order."""
        rows = sorted((r for r in self.rows if r.controller == controller),
                      key=lambda r: r.sample)
        return np.array([r.tip_rmse_mm for r in rows])

    def stats(self, controller: str) -> tuple[float, float, float]:
        """Median, 90th percentile and worst (largest) tip RMSE of ``controller`` (mm)."""
        x = self.tip_rmse(controller)
        return float(np.median(x)), float(np.percentile(x, 90)), float(np.max(x))

    def wins(self, better: str, than: str) -> float:
        """Fraction of the draws on which ``better``'s tip RMSE is below ``than``'s."""
        a, b = self.tip_rmse(better), self.tip_rmse(than)
        return float(np.mean(a < b))


@dataclass(frozen=True)
class ArmReport:
    """Rows of :func:`arm_report` and its settings; ``sweep``: the perturbed-arm sweep."""

    rows: tuple[ArmReportRow, ...]
    model: str
    lead_in_s: float
    quick: bool
    sweep: ArmSweep | None = None


#: The report's perturbed-arm sweep (full run; ``quick``: 2 arms on a 20 s square, 3 s
#: lead-in). The guard's 25 % covers ±20 % drawn on top of the twin's own spreads (down to
#: 0.96 x 0.8 = 0.77 of the model's conductance).
SWEEP_SETTINGS: dict[str, Any] = {"samples": 16, "seed": 13, "spread": 0.2,
                                  "payload_kg": (0.0, 0.02), "guard_model_error": 0.25,
                                  "trajectory": "square"}


def _sweep_case(sc: ArmScenario) -> dict[str, Any]:
    """A worker's run: one scenario's row (module level, so a process pool can call it)."""
    return dict(sc.run().row())


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """One BLAS/OpenMP thread in the environment that spawned workers inherit."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    os.environ.update(dict.fromkeys(keys, "1"))
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_rows(scenarios: Sequence[ArmScenario], jobs: int,
              on_run: Callable[[str], None] | None) -> list[dict[str, Any]]:
    if jobs <= 1 or len(scenarios) <= 1:
        out = []
        for sc in scenarios:
            if on_run is not None:
                on_run(f"perturbed arm {sc.plant_params().name}: {sc.controller.value}")
            out.append(_sweep_case(sc))
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with _one_thread(), ProcessPoolExecutor(min(jobs, len(scenarios)),
                                            mp_context=mp.get_context("spawn")) as pool:
        if on_run is not None:
            on_run(f"{len(scenarios)} perturbed-arm runs on {jobs} workers")
        return list(pool.map(_sweep_case, scenarios))


def arm_sweep(model: ArmParams | None = None, *, samples: int = 16, seed: int = 13,
              spread: float = 0.2, payload_kg: tuple[float, float] = (0.0, 0.02),
              guard_model_error: float = 0.25, trajectory: str = "square",
              period_s: float | None = None, lead_in_s: float = 20.0,
              controllers: Sequence[ArmController] = _REPORT_CONTROLLERS, jobs: int = 1,
              on_run: Callable[[str], None] | None = None) -> ArmSweep:
    """Every controller on ``samples`` seeded perturbed arms (:func:`random_arms`).

    Parameters
    ----------
    model
        The controllers' arm (default ``arm3``); the plants are its perturbed twins.
    samples, seed, spread, payload_kg
        The draws (:func:`random_arms`).
    guard_model_error
        The thermal guard of every run is safe for this model error (:class:`ArmScenario`).
    trajectory, period_s, lead_in_s
        The path (default period: the path's own) and the lead-in (s).
    controllers
        What to run on every arm.
    jobs
        Worker processes (1: here, in order; the rows are the same either way).
    on_run
        Called with a description before each run (progress).
    """
    from tcawrist.control.arm_references import ARM_TRAJECTORIES

    model = model or load_arm("arm3")
    draws = random_arms(model, samples, seed, spread, payload_kg)
    period = (float(ARM_TRAJECTORIES[trajectory][1]["period_s"]) if period_s is None
              else float(period_s))
    opts = () if period_s is None else (("period_s", period),)
    pairs = [(d, ArmScenario(model=model, plant=d.plant, controller=c, trajectory=trajectory,
                             trajectory_options=opts, lead_in_s=lead_in_s,
                             guard_model_error=guard_model_error))
             for d in draws for c in controllers]
    got = _run_rows([sc for _, sc in pairs], jobs, on_run)
    rows = []
    for (d, sc), r in zip(pairs, got, strict=True):
        rows.append(ArmSweepRow(d.sample, sc.controller.value, float(r["tip_rmse_mm"]),
                                float(r["tip_me_mm"]), float(r["max_true_temperature_C"]),
                                int(r["t_max_violations"]), int(r["fallbacks"]),
                                d.extra_payload_kg, d.errors))
    return ArmSweep(tuple(rows), samples, seed, spread, (float(payload_kg[0]),
                    float(payload_kg[1])), trajectory, period, lead_in_s, guard_model_error)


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
               sweep_samples: int | None = None, jobs: int = 1,
               on_run: Callable[[str], None] | None = None) -> ArmReport:
    """PID vs NMPC on the arm's twin and perturbed twins (the reproduction's arm section).

    Parameters
    ----------
    model
        The controllers' arm (default ``arm3``).
    quick
        Only the twin, and every path at a third of its period; a sweep of 2 arms on a
        20 s square (a smoke test: about 4 s more).
    plants
        Labels of :func:`perturbed_arms` to run (default: all; the twin only when quick).
    trajectories, controllers
        What to run.
    sweep_samples
        Perturbed arms of the sweep (:func:`arm_sweep` with :data:`SWEEP_SETTINGS`);
        default 16, 2 when quick; 0 leaves the sweep out.
    jobs
        Worker processes of the sweep.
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
            # a perturbed twin is a plant the controllers do not know: every guard there is
            # safe for the sweep's model error (the twin keeps the paper's nominal guard)
            gme = 0.0 if label == "twin" else float(SWEEP_SETTINGS["guard_model_error"])
            for c in controllers:
                sc = ArmScenario(model=model, plant=arms[label], controller=c,
                                 trajectory=traj, trajectory_options=opts, lead_in_s=lead,
                                 guard_model_error=gme)
                if on_run is not None:
                    on_run(f"{label}: {traj}, {c.value}")
                rows.append(_row(label, sc, sc.run()))
    n = (2 if quick else SWEEP_SETTINGS["samples"]) if sweep_samples is None else sweep_samples
    sweep = None
    if n > 0:
        cfg = {k: v for k, v in SWEEP_SETTINGS.items() if k != "samples"}
        sweep = arm_sweep(model, samples=n, controllers=controllers, jobs=jobs, on_run=on_run,
                          period_s=20.0 if quick else None, lead_in_s=3.0 if quick else lead,
                          **cfg)
    return ArmReport(tuple(rows), model.name, lead, quick, sweep)


def format_arm_report(report: ArmReport) -> str:
    """Markdown tables of an :class:`ArmReport` (pure)."""
    out = [f"### The arm ({report.model}): PID per module against the whole-arm NMPC",
           "",
           f"Tip error in the top view after a {report.lead_in_s:g} s lead-in (mm); bend "
           "RMSE per module from the mount (°); hottest TCA (°C); controller time per call "
           "(median / p99, ms). The twin runs behind the nominal thermal guard; every other "
           f"plant behind a guard safe for a "
           f"{float(SWEEP_SETTINGS['guard_model_error']) * 100:g} % model error."
           + (" Quick run: periods divided by 3." if report.quick else ""), ""]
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
    if report.sweep is not None:
        out += _format_sweep(report.sweep, report.model)
    return "\n".join(out)


def _format_sweep(sw: ArmSweep, model: str) -> list[str]:
    lo, hi = (x * 1e3 for x in sw.payload_kg)
    out = [f"**{sw.samples} perturbed arms** (predicted ᵖ by simulation): twins of {model} "
           f"with each module's k, c, λ and C_th scaled by 1 + e, e uniform in "
           f"±{sw.spread * 100:g} % (independent per module and parameter), and a tip payload "
           f"uniform in {lo:g}–{hi:g} g that the controllers are not told; seed {sw.seed}. "
           f"The {sw.trajectory} of period {sw.period_s:g} s after a {sw.lead_in_s:g} s "
           f"lead-in; every thermal guard safe for a {sw.guard_model_error * 100:g} % model "
           "error. The same plants as `tcawrist sweep examples/sweeps/arm_perturbed.toml`.",
           "",
           "| controller | arms | tip RMSE median ᵖ (mm) | p90 ᵖ (mm) | worst ᵖ (mm) | "
           "worst tip ME ᵖ (mm) | T max ᵖ (°C) | runs past T_max | fallbacks |",
           "|---|---|---|---|---|---|---|---|---|"]
    for c in sw.controllers:
        rows = [r for r in sw.rows if r.controller == c]
        med, p90, worst = sw.stats(c)
        out.append(f"| {c} | {len(rows)} | {med:.2f} | {p90:.2f} | {worst:.2f} | "
                   f"{max(r.tip_me_mm for r in rows):.2f} | "
                   f"{max(r.max_true_temperature_C for r in rows):.1f} | "
                   f"{sum(r.t_max_violations > 0 for r in rows)} | "
                   f"{sum(r.fallbacks for r in rows)} |")
    out.append("")
    nmpc = ArmController.NMPC.value
    if nmpc in sw.controllers:
        wins = [f"{c} on {round(sw.wins(nmpc, c) * sw.samples)} of {sw.samples} arms "
                f"({sw.wins(nmpc, c) * 100:.0f} %)" for c in sw.controllers if c != nmpc]
        if wins:
            out += [f"The NMPC's tip RMSE is below {' and '.join(wins)} ᵖ.", ""]
    return out
