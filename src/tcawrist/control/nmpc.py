"""Nonlinear model predictive control of the TCA wrist (Section IV-B of the paper).

:class:`NmpcController` implements the :class:`~tcawrist.control.base.Controller`
protocol. Each call

1. updates the temperature estimate (:mod:`tcawrist.control.estimators`) with the powers
   sent in the last period and the IMU reading;
2. updates the output disturbance (measured minus predicted top view, low-pass filtered);
3. runs ``sqp_iterations`` Gauss-Newton SQP iterations (1 = real-time iteration) on the
   condensed multiple-shooting OCP of :mod:`tcawrist.control.nmpc_ocp`, warm-started by
   the previous plan shifted to the current time;
4. returns the first move, clipped to ``[0, P_max]``.

Any failure of the solve (QP solver error, non-finite numbers, a timeout, an injected
failure) never raises: the controller sends the previous plan shifted to now
(``Status.FALLBACK_SHIFTED``), or zero power when there is none left
(``Status.FALLBACK_ZERO``), and records why in ``StepRecord.extra["error"]``.

Design choices (grid, quasi-static model, weight units) and their closed-loop evidence
are in docs/nmpc.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tcawrist.control.base import Reference, Status, StepRecord
from tcawrist.control.estimators import (
    OpenLoopThermal,
    TemperatureEstimator,
    ThermalEkf,
    top_view,
)
from tcawrist.control.nmpc_config import AngleUnit, EstimatorKind, NmpcConfig, QpSolver
from tcawrist.control.nmpc_ocp import CondensedOcp, StepQp
from tcawrist.control.nmpc_qp import DenseQp, QpError
from tcawrist.control.safety import relaxed_conductance_scale
from tcawrist.interfaces import PlantSpec
from tcawrist.model.wrist import WristModel
from tcawrist.params import WristParams

__all__ = ["NmpcController", "NmpcConfig", "AngleUnit", "EstimatorKind", "QpSolver",
           "SolveTimeoutError", "OcpSolution", "make_estimator"]


@dataclass(frozen=True)
class OcpSolution:
    """What one OCP solve returns.

    Attributes
    ----------
    moves
        Optimal moves (N x 3, W).
    top_view
        Predicted top view at stages 1..p (p x 2, rad), disturbance included.
    iterations
        QP solver iterations (summed; 0 where the solver does not report them).
    sqp_iterations
        SQP iterations.
    cost
        Cost (at the last linearisation point).
    """

    moves: np.ndarray
    top_view: np.ndarray
    iterations: int
    sqp_iterations: int
    cost: float


class SolveTimeoutError(RuntimeError):
    """The solve ran past ``NmpcConfig.timeout_s``."""


def make_estimator(model: WristModel, config: NmpcConfig, dt: float, *,
                   compiled: bool = True) -> TemperatureEstimator:
    """The temperature estimator that ``config.estimator`` names (``compiled``: the EKF's
    update as one compiled call, else its numpy reference)."""
    if config.estimator is EstimatorKind.EKF:
        return ThermalEkf(model, dt, process_std_K=config.ekf_process_std_K,
                          measurement_std_deg=config.ekf_measurement_std_deg,
                          compiled=compiled)
    if config.estimator is EstimatorKind.ADAPTIVE:
        return ThermalEkf(model, dt, process_std_K=config.ekf_process_std_K,
                          measurement_std_deg=config.ekf_measurement_std_deg,
                          estimate_thermal_mass=True, conductance_std=0.35,
                          thermal_mass_std=0.35, conductance_rate_std=0.004,
                          thermal_mass_rate_std=0.004, compiled=compiled)
    return OpenLoopThermal(model, dt)


class NmpcController:
    """NMPC with quasi-static prediction model, condensed SQP/RTI and safe fallbacks.

    Parameters
    ----------
    model
        The controller's model (e.g. ``WristModel(params.load("paper"))``).
    config
        Settings (default :class:`NmpcConfig()`).
    dt
        Control period (s).
    estimator
        Temperature estimator; default: the one ``config.estimator`` names.
    failure
        Test hook: called with ``t`` before each solve; returning True makes that solve
        fail as a QP solver failure would.
    record_prediction
        Fill ``StepRecord.prediction`` and ``extra["predicted_temperatures_C"]``,
        ``extra["cost"]``, ``extra["qp_iterations"]`` (off by default: nothing in the loop
        reads them; they cost tens of µs a step, docs/nmpc.md). ``extra["temperatures_C"]``,
        ``extra["bias_rad"]`` and, after a failure, ``extra["error"]`` are always there.

    Attributes
    ----------
    preview_times : ndarray
        Offsets (s) from now of the prediction stages at which the controller wants
        ``Reference.preview`` rows ``(theta, phi)``.
    """

    def __init__(self, model: WristModel, config: NmpcConfig | None = None, dt: float = 0.1,
                 *, estimator: TemperatureEstimator | None = None,
                 failure: Callable[[float], bool] | None = None,
                 record_prediction: bool = False) -> None:
        if not dt > 0:
            raise ValueError(f"NmpcController: dt must be > 0 s, got {dt}")
        self.model = model
        self.config = config or NmpcConfig()
        self.dt = float(dt)
        self.ocp = CondensedOcp(model, self.config)
        p, N = self.ocp.p, self.ocp.N
        self.qp = DenseQp(3 * N, 3 * p, self.config.qp_solver)
        self.preview_times = self.config.step_s * np.arange(1, p + 1)
        self.estimator = estimator or make_estimator(model, self.config, self.dt)
        self.failure = failure
        self.record_prediction = bool(record_prediction)
        #: gain of the output disturbance's low-pass filter per call (0: off)
        self._alpha = (self.dt / (self.config.output_bias_time_s + self.dt)
                       if self.config.output_bias_time_s > 0 else 0.0)
        self._no_offset = np.zeros(2)
        self._h_steps = [self.config.step_s * j for j in range(self.ocp.N)]
        self._shift_rows: dict[float, np.ndarray] = {}
        self._no_prediction = np.empty((0, 2))
        self.max_power = np.full(3, float(self.ocp.max_power))
        self._lbx = np.zeros(3 * N)
        self._ubx = np.tile(self.max_power, N)
        self.qp.set_constant(self.ocp.G, self._lbx, self._ubx)
        #: wall-clock budget applies only where time is real (see :meth:`attach`)
        self.realtime = False
        self.reset()

    def attach(self, spec: PlantSpec) -> None:
        """Plan within the plant's input limits; use the wall-clock budget only in real time.

        The upper bound of every move becomes ``min(P_max of the model or config,
        spec.max_power_W)`` per channel. In simulation (``spec.realtime`` False) a solve is
        bounded by ``sqp_iterations`` alone, so results do not depend on machine load.
        """
        up = np.minimum(float(self.ocp.max_power), np.asarray(spec.max_power_W, float))
        if up.shape != (3,):
            raise ValueError(f"NmpcController: the plant has {up.size} channels, the model 3")
        self.max_power = up
        self._ubx = np.tile(up, self.ocp.N)
        self.qp.set_constant(self.ocp.G, self._lbx, self._ubx)
        self.realtime = bool(spec.realtime)

    def applied(self, u: np.ndarray) -> None:
        """The powers the plant applied in the period just commanded (W): the estimator
        advances with these, not with what this controller asked for."""
        self._u_sent = np.array(u, dtype=float).reshape(3)

    def learned_params(self, name: str | None = None) -> WristParams:
        """The model's parameter set with what the estimator learned (conductance and
        thermal-mass scales), e.g. to save with :func:`tcawrist.params.to_toml` and give
        to ``track --model``, ``rig run --model`` or ``identify --params``."""
        p = self.model.params
        s = float(getattr(self.estimator, "conductance_scale", 1.0))
        m = float(getattr(self.estimator, "thermal_mass_scale", 1.0))
        return dataclasses.replace(p.replace(tca={
            "conductance_W_per_K": p.tca.conductance_W_per_K * s,
            "thermal_mass_J_per_K": p.tca.thermal_mass_J_per_K * m}),
            name=name or f"{p.name}+learned",
            description=f"{p.name} with the NMPC estimator's conductance x{s:.4f} and "
                        f"thermal mass x{m:.4f}")

    def guard_time_scale(self) -> float | None:
        """The estimator's upper bound on the plant's thermal time constant relative to the
        model's (:meth:`~tcawrist.control.estimators.ThermalEkf.time_scale_bound`), for the
        loop's guard; None unless this is the adaptive NMPC. The OCP plans inside the guard
        that this bound relaxes (:func:`~tcawrist.control.safety.relaxed_conductance_scale`).
        """
        if self.config.estimator is not EstimatorKind.ADAPTIVE:
            return None
        if self._time_bound is None:  # once per estimate (the step and the loop share it)
            bound = getattr(self.estimator, "time_scale_bound", None)
            self._time_bound = None if bound is None else bound()
        return self._time_bound

    def seed_temperatures(self, temperatures: np.ndarray) -> None:
        """Start the temperature estimate from ``temperatures`` (°C), e.g. a hot rig."""
        self.estimator.reset(np.asarray(temperatures, float))
        self._time_bound = None

    def __repr__(self) -> str:
        c = self.config
        return (f"NmpcController({self.model!r}, h={c.step_s:g} s, p={c.prediction_steps}, "
                f"N={c.control_steps}, sqp_iterations={c.sqp_iterations})")

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the plan, the estimates and the last input."""
        self.estimator.reset()
        self._time_bound: float | None = None
        if self.ocp.set_thermal_scales(1.0, 1.0):
            self.qp.set_constant(self.ocp.G, self._lbx, self._ubx)
        self.ocp.set_guard_scale(self.config.guard_conductance_scale)
        self._plan: np.ndarray | None = None  # moves (N x 3) computed at _plan_t
        self._plan_t = 0.0
        self._u_sent: np.ndarray | None = None
        self._bias = np.zeros(2)
        self._residual = np.zeros(2)

    def shifted_plan(self, t: float) -> np.ndarray | None:
        """The last plan's moves at the stages of a horizon starting at ``t``, or None.

        None when there is no plan or it ended before ``t``.
        """
        if self._plan is None:
            return None
        h, last = self.config.step_s, self.ocp.N - 1
        elapsed = t - self._plan_t
        if elapsed < -1e-9 or elapsed >= self.config.horizon_s:
            return None
        # stage j of the new horizon starts inside move floor((elapsed + h j) / h) of the
        # plan; a function of elapsed alone, which takes few distinct values in a loop of
        # fixed period (remembered, at most 256 of them)
        rows = self._shift_rows.get(elapsed)
        if rows is None:
            rows = np.array([min(math.floor((elapsed + hj) / h + 1e-9), last)
                             for hj in self._h_steps])
            if len(self._shift_rows) >= 256:
                self._shift_rows.clear()
            self._shift_rows[elapsed] = rows
        return self._plan[rows]

    # ------------------------------------------------------------------ reference
    def _preview(self, reference: Reference) -> np.ndarray | tuple[float, float]:
        """The reference ``(theta, phi)`` at stages 1..p (p x 2, rad), or the one pose
        held over the horizon when there is no preview."""
        if reference.preview is None:
            return float(reference.theta), float(reference.phi)
        pv = np.asarray(reference.preview, dtype=float)
        if pv.shape != (self.ocp.p, 2):
            raise ValueError(f"NmpcController: Reference.preview must have shape "
                             f"({self.ocp.p}, 2) (rows at controller.preview_times), got "
                             f"{pv.shape}")
        return pv

    def _reference(self, reference: Reference) -> np.ndarray:
        """Reference top view at stages 1..p (p x 2, rad)."""
        pv = self._preview(reference)
        if isinstance(pv, tuple):
            return np.tile(top_view(*pv), (self.ocp.p, 1))
        return np.column_stack([pv[:, 0] * np.cos(pv[:, 1]), pv[:, 0] * np.sin(pv[:, 1])])

    # ------------------------------------------------------------------ the solver
    def solve_ocp(self, T: np.ndarray, U: np.ndarray, ref: np.ndarray, u_prev: np.ndarray,
                  bias: np.ndarray, start: float) -> OcpSolution:
        """Gauss-Newton SQP on the condensed OCP from the moves ``U`` (N x 3).

        Runs at most ``sqp_iterations`` iterations (1: RTI), stops early when the step is
        below ``sqp_tolerance``, and starts no iteration after ``timeout_s`` has passed
        since ``start`` (``time.perf_counter()``). Raises on any solver failure.
        (Override to plug in another solver: the benchmark does.)
        """
        cfg = self.config
        qp_iterations, sqp = 0, 0
        for sqp in range(1, cfg.sqp_iterations + 1):  # noqa: B007
            data = self.ocp.qp(T, U, ref, u_prev, bias)
            res = self.qp.solve(data.H, data.g, None, data.ub_a, None, None, U.ravel())
            qp_iterations += max(res.iterations, 0)
            step = res.x - U.ravel()
            z_lin = data.top_view.ravel() + data.jacobian @ step
            U = res.x.reshape(self.ocp.N, 3)
            if (float(np.max(np.abs(step))) < cfg.sqp_tolerance
                    or (self.realtime and time.perf_counter() - start > cfg.timeout_s)):
                break
        return OcpSolution(moves=U, top_view=z_lin.reshape(self.ocp.p, 2),
                           iterations=qp_iterations, sqp_iterations=sqp, cost=data.cost)

    # ------------------------------------------------------------------ one step
    def __call__(self, t: float, measurement: tuple[float, float],
                 reference: Reference) -> StepRecord:
        """Powers (W) for the period starting at ``t`` (see the module docstring)."""
        start = time.perf_counter()
        cfg = self.config
        fast = type(self).solve_ocp is NmpcController.solve_ocp
        if fast:
            preview = self._preview(reference)
        else:
            ref = self._reference(reference)
        T = self.estimator.update(self._u_sent, measurement)
        self._time_bound = None  # a new estimate: its bound is computed once, when asked
        if cfg.estimator is EstimatorKind.ADAPTIVE:
            if self.ocp.set_thermal_scales(self.estimator.conductance_scale,
                                           self.estimator.thermal_mass_scale):
                self.qp.set_constant(self.ocp.G, self._lbx, self._ubx)
            g = cfg.guard_conductance_scale
            self.ocp.set_guard_scale(relaxed_conductance_scale(g, g, self.guard_time_scale()))
        offset = getattr(self.estimator, "output_offset", None)
        offset = self._no_offset if offset is None else np.asarray(offset, float)
        u_prev = np.zeros(3) if self._u_sent is None else self._u_sent
        warm = self.shifted_plan(t)
        U = np.tile(u_prev, (self.ocp.N, 1)) if warm is None else warm
        if fast:  # the disturbance filter and the first QP in one compiled call
            data = self.ocp.step_qp(T, U, preview, measurement, offset, self._residual,
                                    self._alpha, u_prev)
            self._residual = data.residual.copy()
            self._bias = data.bias.copy()
        else:
            th_m, ph_m = float(measurement[0]), float(measurement[1])
            z_meas = np.array([th_m * math.cos(ph_m), th_m * math.sin(ph_m)])
            z_model = self.ocp.top_view_of(T)
            if self._alpha > 0:
                self._residual = self._residual + self._alpha * (
                    z_meas - z_model - offset - self._residual)
            self._bias = offset + self._residual
        extra: dict = {"temperatures_C": T.copy(), "bias_rad": self._bias}
        record = self.record_prediction
        pred_z = None
        try:
            if self.failure is not None and self.failure(t):
                raise QpError("injected failure")
            if fast:
                sol = self._solve_step(data, U, u_prev, start, record)
            else:
                sol = self.solve_ocp(T, U.copy(), ref, u_prev, self._bias, start)
            if self.realtime and time.perf_counter() - start > cfg.timeout_s:
                raise SolveTimeoutError(f"solve exceeded timeout_s = {cfg.timeout_s:g} s")
            U = np.minimum(np.maximum(sol.moves, 0.0), self.max_power)  # = np.clip, faster
            status = Status.OK
            self._plan, self._plan_t = U, t
            u = U[0].copy()
            iterations = sol.sqp_iterations
            if record:
                pred_z = sol.top_view
                extra["qp_iterations"] = sol.iterations
                extra["predicted_temperatures_C"] = self.ocp.temperatures(T, U)
                extra["cost"] = sol.cost
        except Exception as exc:  # noqa: BLE001 -- a controller must never crash the loop
            extra["error"] = f"{type(exc).__name__}: {exc}"
            shifted = self.shifted_plan(t)
            if shifted is None:
                status, u = Status.FALLBACK_ZERO, np.zeros(3)
            else:
                status, u = Status.FALLBACK_SHIFTED, shifted[0].copy()
                if record:
                    Tp = self.ocp.temperatures(T, shifted)
                    pred_z = self.ocp.static(Tp)[0] + self._bias
                    extra["predicted_temperatures_C"] = Tp
        if not all(map(math.isfinite, u.tolist())):
            status, u = Status.FALLBACK_ZERO, np.zeros(3)
        if status is not Status.OK:
            iterations = 0
            u = np.clip(u, 0.0, self.max_power)
        self._u_sent = u
        prediction = None
        if pred_z is not None:
            prediction = np.column_stack([np.hypot(pred_z[:, 0], pred_z[:, 1]),
                                          np.mod(np.arctan2(pred_z[:, 1], pred_z[:, 0]),
                                                 2 * math.pi)])
        return StepRecord(u=u, status=status, solve_time_s=time.perf_counter() - start,
                          iterations=iterations, prediction=prediction, extra=extra)

    def _solve_step(self, data: StepQp, U: np.ndarray, u_prev: np.ndarray, start: float,
                    record: bool) -> OcpSolution:
        """:meth:`solve_ocp` on the QP data of :meth:`CondensedOcp.step_qp` (the same
        iterations, stopping rule and result; the prediction and cost only if ``record``)."""
        cfg = self.config
        qp_iterations = 0
        x = np.ravel(U)
        for sqp in range(1, cfg.sqp_iterations + 1):  # noqa: B007
            if sqp > 1:
                data = self.ocp.relinearise(x)
            res = self.qp.solve(data.H, data.g, None, data.ub_a, None, None, x)
            qp_iterations += max(res.iterations, 0)
            x_lin, x = x, res.x
            if (sqp == cfg.sqp_iterations
                    or float(np.max(np.abs(x - x_lin))) < cfg.sqp_tolerance
                    or (self.realtime and time.perf_counter() - start > cfg.timeout_s)):
                break
        top_view, cost = self._no_prediction, math.nan
        if record:
            # linearised prediction: z + (J / w) step, as solve_ocp's
            dz = (data.J @ (x - x_lin)) / self.ocp._w_rows
            top_view = data.top_view + dz.reshape(self.ocp.p, 2)
            cost = self.ocp.cost_of(data.error, x_lin, u_prev)
        return OcpSolution(moves=x.reshape(self.ocp.N, 3), top_view=top_view,
                           iterations=qp_iterations, sqp_iterations=sqp, cost=cost)
