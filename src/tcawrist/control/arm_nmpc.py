"""NMPC of the whole arm: 2N DOF, 3N channels, on the coupled quasi-static model.

The wrist's NMPC (:mod:`tcawrist.control.nmpc`) generalised to N modules:

* **states**: the 3N TCA temperatures, stepped by the exact ZOH discretisation of Eq. (1)
  per channel (:class:`~tcawrist.model.thermal.ThermalStep`, each module's lumped
  constants: :func:`~tcawrist.control.arm_safety.arm_thermal_step`);
* **pose**: the *coupled* static equilibrium of the whole arm under gravity and payload
  (:func:`tcawrist.model.arm_statics.arm_static_map`: unrolled Newton from each stage's
  last prediction, Jacobian by the implicit-function theorem): every module's pose depends
  on every temperature, through the loads the modules carry for each other;
* **output**: the tip's top view (mm) and, with a small weight, each module's top view
  (deg) toward the IK's poses (the arm is redundant: 2N DOF for a 2-D tip; the module
  term picks the configuration, the tip term the accuracy);
* **OCP**: multiple shooting condensed exactly (linear thermal model) to a QP in the moves,
  ``0 <= u <= P_max`` per channel, predicted ``T <= T_max`` per channel, Gauss-Newton
  SQP (1 iteration: RTI) warm-started by the shifted plan, solved by DAQP
  (:class:`~tcawrist.control.nmpc_qp.DenseQp`);
* **fallback**: any failure sends the shifted previous plan (``FALLBACK_SHIFTED``) or zero
  power (``FALLBACK_ZERO``); a controller never raises into the loop;
* **estimator**: open-loop thermal model (the paper's) or an EKF of the 3N temperatures
  on the N IMU top views through the same static map (:class:`ArmThermalEkf`), plus the
  wrist's low-pass output disturbance on every output.

Weights: ``R`` and ``S`` are per W of one TCA, so a channel of ``n`` TCAs has them divided
by ``n^2``. Speed: ``benchmarks/arm_nmpc_speed.py``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from tcawrist.control.arm_safety import arm_thermal_step
from tcawrist.control.base import Reference, Status, StepRecord
from tcawrist.control.nmpc_config import QpSolver
from tcawrist.control.nmpc_ocp import condense
from tcawrist.control.nmpc_qp import DenseQp, QpError
from tcawrist.interfaces import PlantSpec
from tcawrist.model import kinematics as kin
from tcawrist.model.arm import ArmModel
from tcawrist.model.arm_statics import arm_static_map, arm_tip_map, n_outputs
from tcawrist.model.compiled import BufferedFunction
from tcawrist.model.thermal import ThermalStep

__all__ = ["ArmEstimator", "ArmNmpcConfig", "ArmNmpc", "ArmCondensedOcp", "ArmOpenLoop",
           "ArmThermalEkf"]

_DEG = math.pi / 180


class ArmEstimator(StrEnum):
    """Where the arm NMPC's temperatures come from."""

    OPEN_LOOP = "open_loop"  #: Eq. (1) with the powers applied (the paper's)
    EKF = "ekf"  #: EKF on the module IMUs through the coupled static map


@dataclass(frozen=True)
class ArmNmpcConfig:
    """Settings of :class:`ArmNmpc`.

    Attributes
    ----------
    step_s, prediction_steps, control_steps
        Prediction grid step (s), horizon ``p`` and control horizon ``N_c`` (moves).
    tip_weight
        Weight on the tip's top-view error (per mm^2).
    pose_weight
        Weight on each module's top-view error against the IK poses (per deg^2).
    r_weight, s_weight
        Input variation and magnitude weights, per W^2 of one TCA.
    max_temperature_C
        Temperature bound (°C); None: the lowest module supply limit.
    temperature_margin_K
        Keep the predicted temperatures this far below the bound (K).
    sqp_iterations, sqp_tolerance, timeout_s
        As for the wrist (:class:`~tcawrist.control.nmpc_config.NmpcConfig`); the
        wall-clock budget applies only in real time.
    estimator
        :class:`ArmEstimator`.
    output_bias_time_s
        Low-pass time constant of the output disturbance (s); 0: off.
    ekf_process_std_K, ekf_measurement_std_deg
        EKF noise levels (K per sqrt(s); deg per top-view component).
    qp_solver
        QP backend.
    """

    step_s: float = 1.0
    prediction_steps: int = 20
    control_steps: int = 8
    tip_weight: float = 4.0
    pose_weight: float = 0.5
    r_weight: float = 2.0
    s_weight: float = 0.05
    max_temperature_C: float | None = None  # noqa: N815
    temperature_margin_K: float = 0.0  # noqa: N815
    sqp_iterations: int = 1
    sqp_tolerance: float = 1e-4
    timeout_s: float = 0.05
    estimator: ArmEstimator = ArmEstimator.EKF
    output_bias_time_s: float = 2.0
    ekf_process_std_K: float = 0.05  # noqa: N815
    ekf_measurement_std_deg: float = 0.1
    qp_solver: QpSolver = QpSolver.DAQP

    def __post_init__(self) -> None:
        object.__setattr__(self, "estimator", ArmEstimator(self.estimator))
        object.__setattr__(self, "qp_solver", QpSolver(self.qp_solver))
        if not self.step_s > 0:
            raise ValueError(f"ArmNmpcConfig.step_s must be > 0 s, got {self.step_s}")
        if not 1 <= self.control_steps <= self.prediction_steps:
            raise ValueError("ArmNmpcConfig: need 1 <= control_steps <= prediction_steps, got "
                             f"{self.control_steps}, {self.prediction_steps}")
        for name in ("tip_weight", "pose_weight", "r_weight", "s_weight",
                     "temperature_margin_K", "output_bias_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"ArmNmpcConfig.{name} must be finite and >= 0, got {v}")
        if self.r_weight + self.s_weight <= 0:
            raise ValueError("ArmNmpcConfig: r_weight + s_weight must be > 0 (a definite QP)")
        if self.sqp_iterations < 1 or not self.timeout_s > 0:
            raise ValueError("ArmNmpcConfig: sqp_iterations >= 1 and timeout_s > 0 required")
        if not (self.ekf_process_std_K > 0 and self.ekf_measurement_std_deg > 0):
            raise ValueError("ArmNmpcConfig: EKF noise levels must be > 0")

    @property
    def horizon_s(self) -> float:
        """Prediction horizon (s)."""
        return self.step_s * self.prediction_steps


class _StaticMap:
    """The compiled coupled static map with its guesses kept per stage."""

    def __init__(self, model: ArmModel, stages: int) -> None:
        self.n, self.stages = model.n, stages
        self._f = BufferedFunction(arm_static_map(model.n, stages, links=model.links))
        self._p = np.asarray(model.p, float)
        self.q_guess = np.zeros((stages, 2 * model.n))

    def __call__(self, T: np.ndarray, polish: float = 1e-9, max_calls: int = 4
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``y`` (s x ny), ``dy/dT`` (s x ny x 3N), ``q`` (s x 2N) at stage temperatures."""
        n, s = self.n, self.stages
        for _ in range(max_calls):
            q, y, dy, r = self._f(np.asarray(T, float).T, self.q_guess.T, self._p)
            q = q.T.copy()
            ok = np.all(np.isfinite(q)) and float(np.max(r)) <= polish
            if np.all(np.isfinite(q)) and np.all(np.sum(q.reshape(s, n, 2) ** 2, -1) < 1):
                self.q_guess = q
            else:  # diverged from a poor guess: restart from the straight arm
                self.q_guess = np.zeros_like(self.q_guess)
            if ok:
                break
        else:
            raise RuntimeError(f"arm static map: residual {float(np.max(r)):.2e} after "
                               f"{max_calls} calls")
        ny = y.shape[0]
        return y.T.copy(), dy.reshape(ny, s, 3 * n).transpose(1, 0, 2).copy(), q


class ArmOpenLoop:
    """Open-loop temperatures: Eq. (1) with the powers applied, per channel."""

    def __init__(self, model: ArmModel, dt: float) -> None:
        self.dt = float(dt)
        self.thermal = arm_thermal_step(model.params, self.dt)
        self.temperatures = np.full(3 * model.n, self.thermal.ambient)

    def reset(self, temperatures: np.ndarray | None = None) -> None:
        """Restart from ``temperatures`` (°C; default ambient)."""
        self.temperatures = (np.full(self.temperatures.size, self.thermal.ambient)
                             if temperatures is None else np.array(temperatures, float))

    def update(self, u: np.ndarray | None, measurement: np.ndarray) -> np.ndarray:
        """Advance one period; the measurement is not used."""
        if u is not None:
            self.temperatures = self.thermal.step(self.temperatures, u)
        return self.temperatures.copy()


class ArmThermalEkf:
    """EKF of the 3N temperatures from the N module IMUs (top views) via the static map.

    Process: the exact ZOH step plus white noise. Measurement: every module's top view
    ``z_i`` (rad) through the coupled static equilibrium, with its exact Jacobian. Each
    module's common-mode heating leaves the poses unchanged and is unobservable; there the
    EKF is as good as the open-loop model (the decay bounds its covariance).
    """

    def __init__(self, model: ArmModel, dt: float, process_std_K: float = 0.05,
                 measurement_std_deg: float = 0.1, initial_std_K: float = 1.0) -> None:
        self.dt, self.n = float(dt), model.n
        self.thermal = arm_thermal_step(model.params, self.dt)
        self._map = _StaticMap(model, 1)
        m = 3 * model.n
        self._Q = np.full(m, process_std_K ** 2 * self.dt)
        self._R = np.eye(2 * model.n) * (measurement_std_deg * _DEG) ** 2
        self._P0 = np.eye(m) * initial_std_K ** 2
        self.reset()

    def reset(self, temperatures: np.ndarray | None = None) -> None:
        """Restart from ``temperatures`` (°C; default ambient)."""
        m = self._P0.shape[0]
        self.temperatures = (np.full(m, self.thermal.ambient) if temperatures is None
                             else np.array(temperatures, float))
        self.P = self._P0.copy()

    def update(self, u: np.ndarray | None, measurement: np.ndarray) -> np.ndarray:
        """Predict with the powers applied in the last period, correct with the IMUs."""
        a = self.thermal.a
        if u is not None:
            self.temperatures = self.thermal.step(self.temperatures, u)
            self.P = a[:, None] * self.P * a[None, :] + np.diag(self._Q)
        meas = np.asarray(measurement, float).reshape(self.n, 2)
        z = kin.top_view(meas[:, 0], meas[:, 1]).ravel()
        y, dy, _ = self._map(self.temperatures[None, :])
        H = dy[0, 2:, :]
        S = H @ self.P @ H.T + self._R
        K = np.linalg.solve(S, H @ self.P).T
        T = self.temperatures + K @ (z - y[0, 2:])
        self.P = (np.eye(T.size) - K @ H) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        self.temperatures = np.maximum(T, self.thermal.ambient)
        return self.temperatures.copy()


class ArmCondensedOcp:
    """The arm's condensed OCP (matrices built once; see the module docstring)."""

    def __init__(self, model: ArmModel, config: ArmNmpcConfig) -> None:
        self.model, self.config = model, config
        self.n, self.m = model.n, 3 * model.n
        self.ny = n_outputs(model.n)
        self.p, self.N = config.prediction_steps, config.control_steps
        arm = model.params
        self.thermal: ThermalStep = arm_thermal_step(arm, config.step_s)
        self.counts = np.repeat([mo.count_per_side for mo in arm.modules], 3).astype(float)
        self.max_power = np.repeat([mo.wrist.max_power_W for mo in arm.modules], 3)
        t_lim = (min(mo.wrist.supply.max_temperature_C for mo in arm.modules)
                 if config.max_temperature_C is None else float(config.max_temperature_C))
        self.max_temperature = t_lim - config.temperature_margin_K
        p, N, m = self.p, self.N, self.m
        E, self.G, self.decay = condense(self.thermal, p, N)
        self.E = E
        self.G3 = self.G.reshape(p, m, m * N)
        D = np.eye(m * N) - np.eye(m * N, k=-m)
        per_tca = 1.0 / self.counts ** 2
        Rb = np.tile(config.r_weight * per_tca, N)
        Sb = np.tile(config.s_weight * per_tca, p)
        self.D, self.Rb = D, Rb
        self.H_rs = 2 * (D.T @ (Rb[:, None] * D) + E.T @ (Sb[:, None] * E))
        self.Sb_moves = E.T @ Sb
        w = np.concatenate([np.full(2, math.sqrt(config.tip_weight) * 1e3),
                            np.full(2 * self.n, math.sqrt(config.pose_weight) / _DEG)])
        self.w = w
        self._w_rows = np.tile(w, p)
        self.static = _StaticMap(model, p)

    def free_response(self, T0: np.ndarray) -> np.ndarray:
        """Zero-power temperatures at stages 1..p (p x 3N)."""
        Ta = self.thermal.ambient
        return Ta + self.decay * (np.asarray(T0, float) - Ta)

    def temperatures(self, T0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predicted temperatures at stages 1..p under the moves ``U`` (N_c x 3N)."""
        return self.free_response(T0) + (self.G @ np.ravel(U)).reshape(self.p, self.m)

    def qp(self, T0: np.ndarray, U: np.ndarray, ref: np.ndarray, u_prev: np.ndarray,
           bias: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                       np.ndarray, float]:
        """Gauss-Newton QP at the moves ``U``: ``H, g, ub_a, y (p x ny), dy/dU, cost``."""
        Uf = np.ravel(U)
        T_free = self.free_response(T0)
        T = T_free + (self.G @ Uf).reshape(self.p, self.m)
        y, C, _ = self.static(T)
        y = y + bias
        e = self.w * (y - ref)
        Jz = np.matmul(C, self.G3).reshape(self.ny * self.p, self.m * self.N)
        J = self._w_rows[:, None] * Jz
        r0 = e.ravel() - J @ Uf
        H = 2 * (J.T @ J) + self.H_rs
        dprev = np.zeros(self.m * self.N)
        dprev[:self.m] = u_prev
        g = 2 * (J.T @ r0) - 2 * self.D.T @ (self.Rb * dprev)
        du = self.D @ Uf - dprev
        cost = float(e.ravel() @ e.ravel() + du @ (self.Rb * du) + Uf @ (self.Sb_moves * Uf))
        ub = np.maximum(self.max_temperature - T_free, 0.0).ravel()
        return H, g, ub, y, Jz, cost


class ArmNmpc:
    """Whole-arm NMPC (see the module docstring).

    Parameters
    ----------
    model
        The controller's arm model.
    config
        Settings.
    dt
        Control period (s).
    failure
        Test hook: returning True for ``t`` makes that solve fail.

    Attributes
    ----------
    preview_times : ndarray
        Offsets (s) of the prediction stages; the loop hands the reference there as
        ``Reference.preview`` of shape (p, N, 2).
    """

    def __init__(self, model: ArmModel, config: ArmNmpcConfig | None = None, dt: float = 0.1,
                 *, failure: Callable[[float], bool] | None = None) -> None:
        if not dt > 0:
            raise ValueError(f"ArmNmpc: dt must be > 0 s, got {dt}")
        self.model = model
        self.config = config or ArmNmpcConfig()
        self.dt = float(dt)
        self.n = model.n
        self.ocp = ArmCondensedOcp(model, self.config)
        p, N, m = self.ocp.p, self.ocp.N, self.ocp.m
        self.qp = DenseQp(m * N, m * p, self.config.qp_solver)
        self.preview_times = self.config.step_s * np.arange(1, p + 1)
        self.estimator: ArmOpenLoop | ArmThermalEkf = (
            ArmThermalEkf(model, self.dt, self.config.ekf_process_std_K,
                          self.config.ekf_measurement_std_deg)
            if self.config.estimator is ArmEstimator.EKF else ArmOpenLoop(model, self.dt))
        self.failure = failure
        self.max_power = self.ocp.max_power.copy()
        self._lbx = np.zeros(m * N)
        self._set_bounds()
        self.realtime = False
        self._tip = BufferedFunction(arm_tip_map(self.n, p, model.links))
        self._tip1 = BufferedFunction(arm_tip_map(self.n, 1, model.links))
        self._now = _StaticMap(model, 1)
        self._p = np.asarray(model.p, float)
        self.reset()

    def _set_bounds(self) -> None:
        self._ubx = np.tile(self.max_power, self.ocp.N)
        self.qp.set_constant(self.ocp.G, self._lbx, self._ubx)

    def attach(self, spec: PlantSpec) -> None:
        """Plan within the plant's per-channel limits; wall-clock budget only in real time."""
        up = np.asarray(spec.max_power_W, float)
        if up.shape != (self.ocp.m,):
            raise ValueError(f"ArmNmpc: the plant has {up.size} channels, the arm {self.ocp.m}")
        self.max_power = np.minimum(self.ocp.max_power, up)
        self._set_bounds()
        self.realtime = bool(spec.realtime)

    def applied(self, u: np.ndarray) -> None:
        """The powers the plant applied (W): the estimator advances with these."""
        self._u_sent = np.array(u, dtype=float).reshape(self.ocp.m)

    def seed_temperatures(self, temperatures: np.ndarray) -> None:
        """Start the temperature estimate from ``temperatures`` (°C)."""
        self.estimator.reset(np.asarray(temperatures, float))

    def reset(self) -> None:
        """Forget the plan, the estimates and the last input."""
        self.estimator.reset()
        self._plan: np.ndarray | None = None
        self._plan_t = 0.0
        self._u_sent: np.ndarray | None = None
        self._residual = np.zeros(self.ocp.ny)
        self.ocp.static.q_guess[...] = 0.0
        self._now.q_guess[...] = 0.0

    def shifted_plan(self, t: float) -> np.ndarray | None:
        """The last plan's moves on a horizon starting at ``t``, or None."""
        if self._plan is None:
            return None
        h, N = self.config.step_s, self.ocp.N
        elapsed = t - self._plan_t
        if elapsed < -1e-9 or elapsed >= self.config.horizon_s:
            return None
        idx = np.floor((elapsed + h * np.arange(N)) / h + 1e-9).astype(int)
        return self._plan[np.minimum(idx, N - 1)]

    # ------------------------------------------------------------------ outputs
    def _outputs_of_poses(self, poses: np.ndarray, stages: int) -> np.ndarray:
        """``y`` rows (stages x ny) of module poses (stages x N x 2: theta, phi)."""
        th, ph = poses[..., 0], poses[..., 1]
        tx, ty = kin.tilt_from_pose(th, ph)
        Q = np.stack([tx, ty], axis=-1).reshape(stages, 2 * self.n)
        tip = (self._tip if stages == self.ocp.p else self._tip1)(Q.T, self._p)[0]
        z = kin.top_view(th, ph).reshape(stages, 2 * self.n)
        return np.column_stack([np.asarray(tip)[:2].T, z])

    def _reference(self, reference: Reference) -> np.ndarray:
        """Reference outputs at stages 1..p (p x ny)."""
        p = self.ocp.p
        if reference.preview is None:
            now = np.stack([np.broadcast_to(np.asarray(reference.theta, float), (self.n,)),
                            np.broadcast_to(np.asarray(reference.phi, float), (self.n,))], -1)
            return np.tile(self._outputs_of_poses(now[None], 1), (p, 1))
        pv = np.asarray(reference.preview, float)
        if pv.ndim == 2 and self.n == 1:
            pv = pv[:, None, :]
        if pv.shape != (p, self.n, 2):
            raise ValueError(f"ArmNmpc: Reference.preview must have shape ({p}, {self.n}, 2), "
                             f"got {pv.shape}")
        return self._outputs_of_poses(pv, p)

    # ------------------------------------------------------------------ one step
    def __call__(self, t: float, measurement: Any, reference: Reference) -> StepRecord:
        """Powers (W, 3N) for the period starting at ``t``."""
        start = time.perf_counter()
        cfg, ocp = self.config, self.ocp
        meas = np.asarray(measurement, float).reshape(self.n, 2)
        ref = self._reference(reference)
        T = self.estimator.update(self._u_sent, measurement)
        y_meas = self._outputs_of_poses(meas[None], 1)[0]
        y_model = self._now(T[None, :])[0][0]
        if cfg.output_bias_time_s > 0:
            alpha = self.dt / (cfg.output_bias_time_s + self.dt)
            self._residual += alpha * (y_meas - y_model - self._residual)
        bias = self._residual.copy()
        u_prev = np.zeros(ocp.m) if self._u_sent is None else self._u_sent
        warm = self.shifted_plan(t)
        U = np.tile(u_prev, (ocp.N, 1)) if warm is None else warm.copy()
        extra: dict[str, Any] = {"temperatures_C": T.copy(), "bias": bias}
        try:
            if self.failure is not None and self.failure(t):
                raise QpError("injected failure")
            qp_it = 0
            for sqp in range(1, cfg.sqp_iterations + 1):  # noqa: B007
                H, g, ub, y, _, cost = ocp.qp(T, U, ref, u_prev, bias)
                res = self.qp.solve(H, g, None, ub, None, None, U.ravel())
                qp_it += max(res.iterations, 0)
                step = res.x - U.ravel()
                U = res.x.reshape(ocp.N, ocp.m)
                if (float(np.max(np.abs(step))) < cfg.sqp_tolerance
                        or (self.realtime and time.perf_counter() - start > cfg.timeout_s)):
                    break
            if self.realtime and time.perf_counter() - start > cfg.timeout_s:
                raise TimeoutError(f"solve exceeded timeout_s = {cfg.timeout_s:g} s")
            U = np.clip(U, 0.0, self.max_power)
            self._plan, self._plan_t = U, t
            status, u, iterations = Status.OK, U[0].copy(), sqp
            extra.update({"qp_iterations": qp_it, "cost": cost,
                          "predicted_tip_m": y[:, :2] - bias[:2],
                          "predicted_temperatures_C": ocp.temperatures(T, U)})
        except Exception as exc:  # noqa: BLE001 -- a controller never crashes the loop
            extra["error"] = f"{type(exc).__name__}: {exc}"
            shifted = self.shifted_plan(t)
            iterations = 0
            if shifted is None:
                status, u = Status.FALLBACK_ZERO, np.zeros(ocp.m)
            else:
                status, u = Status.FALLBACK_SHIFTED, shifted[0].copy()
        if not np.all(np.isfinite(u)):
            status, u = Status.FALLBACK_ZERO, np.zeros(ocp.m)
        u = np.clip(u, 0.0, self.max_power)
        self._u_sent = u
        return StepRecord(u=u, status=status, solve_time_s=time.perf_counter() - start,
                          iterations=iterations, extra=extra)
