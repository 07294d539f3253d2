"""NMPC of a wrist with fans: heater powers and fan duties optimised together (docs/fans.md).

With fans, cooling is no longer passive: over a grid step of length ``h`` with the
conductance multiplier ``mu_i = 1 + g_i`` held, Eq. (1) steps exactly as

    T+ - T_amb = a_i (T - T_amb) + b_i P,   a_i = exp(-h mu_i lambda_i / C_th,i),
    b_i = (1 - a_i) / (mu_i lambda_i),

which is bilinear in (fan, temperature). The controller predicts with it and linearises it
once per control period around the previous plan shifted to now (real-time iteration, as
:class:`~tcawrist.control.nmpc.NmpcController`), condensing the temperatures exactly along
the linearisation point: ``T = T_bar + G_P (P - P_bar) + G_w (w - w_bar)``, with
time-varying ``G`` built from cumulative products of the decays. Each step's QP data (both
chains and their Jacobians in the moves, the pose map at every stage, the condensed
Jacobian, gradient, guard rows and the output-disturbance filter) is one compiled CasADi
call (:func:`~tcawrist.control.fan_ocp.fan_step_function`); the numpy chains
(:class:`_Chain`) and :meth:`FanNmpcController._qp` are its tested reference
(``compiled=False``).

**Fan variable.** The decision variable of a fan is its *gain fraction* ``w = v^m`` in
``[0, v_max^m]`` (``v`` the duty, ``m`` the fan law's exponent): at a settled speed the
multiplier is then linear in it, ``mu_i = 1 + g_i sum_j W_ij w_j``, where the duty has an
infinite slope at 0 that a linearisation cannot use. The spin-up lag acts on ``w`` in the
prediction (``tau dw_eff/dt = w - w_eff``, exact ZOH over the grid); the duty sent is
``w^(1/m)``. This is exact for one fan per TCA or one shared fan at a settled speed;
with airflow coupling in the model it underestimates the cooling (Jensen), i.e. errs on
the conservative side.

**Cost.** Tracking of the top view (degrees, weight ``Q``) as the wrist NMPC, heater
variation ``R`` and magnitude ``S`` (W), fan magnitude ``S_f w^2`` at every stage (a proxy
of fan power and noise: the electrical power is ``P_fan v^3 = P_fan w^(3/m)``) and fan
variation ``R_f``.

**Planning inside the fan guard.** The controller runs its own copy of the loop's
:class:`~tcawrist.control.fan_guard.FanGuard` (the same credit and model-error scale,
advanced with the applied inputs) and predicts its estimate over the horizon with the
same bilinear step (the guard's conductance, the credited gain, its slower spin-up): the
constraint ``T_guard <= T_max - margin`` is linearised like the dynamics. The first move's
heaters are capped by that guard's exact bound for the coming period. Where even zero
heating keeps a predicted guard temperature above the limit, the row is relaxed to the
zero-heating response, so the QP is always feasible.

**Estimator.** :class:`~tcawrist.control.fan_estimator.FanThermalEkf`, the adaptive EKF
(temperatures, conductance and thermal-mass scales, pose offset) fed the applied fan
duties: the lambda that moves on purpose is in its process model.

Failures never raise: the previous plan shifted to now (``FALLBACK_SHIFTED``), else zero
heating with the fans at full duty (``FALLBACK_ZERO``: cooling is the safe side).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tcawrist.control.base import Reference, Status, StepRecord
from tcawrist.control.fan_estimator import FanThermalEkf
from tcawrist.control.fan_guard import DEFAULT_FAN_CREDIT, DEFAULT_SPIN_UP_FACTOR, FanGuard
from tcawrist.control.fan_ocp import (
    FAN_STEP_INPUTS,
    FAN_STEP_OUTPUTS,
    GUARD_CONSTANTS,
    fan_step_function,
)
from tcawrist.control.nmpc_config import AngleUnit, QpSolver
from tcawrist.control.nmpc_qp import DenseQp, QpError
from tcawrist.interfaces import PlantSpec
from tcawrist.model.compiled import BufferedFunction
from tcawrist.model.fan import FanModel
from tcawrist.model.statics import check_model, static_function
from tcawrist.model.thermal import ThermalStep, thermal_constants
from tcawrist.model.wrist import WristModel
from tcawrist.params import WristParams

__all__ = ["FanNmpcConfig", "FanNmpcController", "lag_matrix", "growing_move_blocks",
           "HORIZON_TIME_CONSTANTS"]


@dataclass(frozen=True)
class FanNmpcConfig:
    """Settings of :class:`FanNmpcController` (module docstring; SI units, degrees for Q).

    Attributes
    ----------
    step_s, prediction_steps, control_steps
        Grid step ``h`` (s), prediction horizon ``p`` and number of moves ``N <= p`` (heater
        and fan moves alike, see ``move_blocks``). ``step_s = None`` (default) scales
        the horizon with the fans: ``p h = 1.2 C_th / (lambda (1 + g_max / 2))``, 1.2 time
        constants at half the fans' gain (0.41 s for `calibrated` with ``g_max = 1.5``,
        0.53 s with 0.7; docs/fans.md, "Grid").
    move_blocks
        Lengths in stages of the ``control_steps`` moves (move blocking), e.g.
        ``(1,) * N`` for moves of one stage each, the last held to the end of the horizon.
        ``None`` (default): lengths growing linearly over the whole horizon
        (:func:`growing_move_blocks`: 1, 2, 3, 3, 4, 5, 6, 6 stages for 8 moves over 30),
        so that the plan reaches the end of the horizon with few variables (docs/fans.md,
        "Moves").
    q_weight, r_weight, s_weight, angle_unit
        Tracking, heater variation and heater magnitude weights, as
        :class:`~tcawrist.control.nmpc_config.NmpcConfig`.
    fan_weight
        ``S_f`` on ``w^2`` of every fan at every stage (``w = v^m``; 1 at full duty).
    fan_rate_weight
        ``R_f`` on the change of ``w`` between moves.
    max_power_W, max_temperature_C
        Heater bound and temperature limit; ``None``: the parameter set's.
    guard_conductance_scale
        The loop guard's model-error scale (``FanGuard.for_model_error``: ``1 - e``).
    guard_credit, guard_spin_up_factor
        The loop guard's fan credit and spin-up factor (planning inside that guard).
    guard_margin_K
        The predicted guard temperature stays this far below the limit (K): covers the
        linearisation and the guard's instant spin-down.
    sqp_iterations, sqp_tolerance, timeout_s
        As :class:`~tcawrist.control.nmpc_config.NmpcConfig` (1 = real-time iteration).
    output_bias_time_s
        Low-pass time constant of the output disturbance (s); 0 disables it.
    ekf_process_std_K, ekf_measurement_std_deg
        EKF noise levels.
    adaptive
        Learn the thermal-mass scale as well (``nmpc-adaptive``'s estimator) and predict
        with the learned scales.
    qp_solver
        QP solver.
    """

    step_s: float | None = None
    prediction_steps: int = 30
    control_steps: int = 8
    move_blocks: tuple[int, ...] | None = None
    q_weight: tuple[float, float] = (25.0, 25.0)
    r_weight: tuple[float, float, float] = (0.5, 0.5, 0.5)
    s_weight: tuple[float, float, float] = (0.1, 0.1, 0.1)
    fan_weight: float = 1.0
    fan_rate_weight: float = 1.0
    angle_unit: AngleUnit = AngleUnit.DEG
    max_power_W: float | None = None  # noqa: N815
    max_temperature_C: float | None = None  # noqa: N815
    guard_conductance_scale: float = 1.0
    guard_credit: float = DEFAULT_FAN_CREDIT
    guard_spin_up_factor: float = DEFAULT_SPIN_UP_FACTOR
    guard_margin_K: float = 1.0  # noqa: N815
    sqp_iterations: int = 1
    sqp_tolerance: float = 1e-4
    timeout_s: float = 0.05
    output_bias_time_s: float = 2.0
    ekf_process_std_K: float = 0.05  # noqa: N815
    ekf_measurement_std_deg: float = 0.1
    adaptive: bool = True
    qp_solver: QpSolver = QpSolver.DAQP

    def __post_init__(self) -> None:
        object.__setattr__(self, "angle_unit", AngleUnit(self.angle_unit))
        object.__setattr__(self, "qp_solver", QpSolver(self.qp_solver))
        if self.step_s is not None and not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ValueError(f"FanNmpcConfig.step_s must be > 0 s, got {self.step_s}")
        if self.prediction_steps < 1 or not 1 <= self.control_steps <= self.prediction_steps:
            raise ValueError("FanNmpcConfig: need 1 <= control_steps <= prediction_steps, got "
                             f"N = {self.control_steps}, p = {self.prediction_steps}")
        if self.move_blocks is not None:
            blocks = tuple(self.move_blocks)
            if (len(blocks) != self.control_steps
                    or any(not isinstance(b, int) or b < 1 for b in blocks)
                    or sum(blocks[:-1]) >= self.prediction_steps):
                raise ValueError(f"FanNmpcConfig.move_blocks: need control_steps = "
                                 f"{self.control_steps} lengths >= 1 (stages) that start "
                                 f"inside the p = {self.prediction_steps} stages, got "
                                 f"{self.move_blocks!r}")
            object.__setattr__(self, "move_blocks", blocks)
        else:
            object.__setattr__(self, "move_blocks", growing_move_blocks(
                self.prediction_steps, self.control_steps))
        for name, n in (("q_weight", 2), ("r_weight", 3), ("s_weight", 3)):
            w = getattr(self, name)
            if len(w) != n or any(not v >= 0 for v in w):
                raise ValueError(f"FanNmpcConfig.{name} must be {n} weights >= 0, got {w!r}")
        for name in ("fan_weight", "fan_rate_weight", "guard_margin_K", "output_bias_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"FanNmpcConfig.{name} must be finite and >= 0, got {v}")
        if self.fan_weight + self.fan_rate_weight <= 0:
            raise ValueError("FanNmpcConfig: fan_weight or fan_rate_weight must be > 0 (the "
                             "QP needs a positive definite Hessian in the fan moves)")
        if not 0 < self.guard_conductance_scale <= 1:
            raise ValueError(f"FanNmpcConfig.guard_conductance_scale must be in (0, 1], got "
                             f"{self.guard_conductance_scale}")
        if not 0 <= self.guard_credit <= 1:
            raise ValueError(f"FanNmpcConfig.guard_credit must be in [0, 1], got "
                             f"{self.guard_credit}")
        if self.sqp_iterations < 1 or not self.timeout_s > 0:
            raise ValueError("FanNmpcConfig: sqp_iterations >= 1 and timeout_s > 0 needed")
        if self.max_power_W is not None and not self.max_power_W > 0:
            raise ValueError(f"FanNmpcConfig.max_power_W must be > 0 W, got "
                             f"{self.max_power_W}")
        if not (self.ekf_process_std_K > 0 and self.ekf_measurement_std_deg > 0):
            raise ValueError("FanNmpcConfig: EKF noise levels must be > 0")

    def grid_step(self, params: WristParams) -> float:
        """The grid step ``h`` (s) for a parameter set with fans (``step_s`` or scaled)."""
        if self.step_s is not None:
            return float(self.step_s)
        lam, cth, _ = thermal_constants(params)
        g = 0.0 if params.fan is None else params.fan.max_gain
        tau = float(np.mean(cth / lam)) / (1.0 + 0.5 * g)
        return HORIZON_TIME_CONSTANTS * tau / self.prediction_steps


#: Horizon of the scaled grid, in time constants at half the fans' gain.
HORIZON_TIME_CONSTANTS = 1.2


def growing_move_blocks(p: int, N: int) -> tuple[int, ...]:
    """Lengths (stages) of ``N`` moves over ``p`` stages growing linearly: one stage each,
    and the ``p - N`` others shared in proportion to ``j`` (the first move stays one stage
    long), rounded by largest remainders so that they sum to ``p``."""
    if not 1 <= N <= p:
        raise ValueError(f"growing_move_blocks: need 1 <= N <= p, got N = {N}, p = {p}")
    if N == 1:
        return (p,)
    extra = p - N  # stages beyond one per move
    w = np.arange(N, dtype=float)
    share = extra * w / w.sum()
    base = np.floor(share).astype(int)
    rest = extra - int(base.sum())
    order = np.argsort(-(share - base), kind="stable")  # ties: the earlier move first
    base[order[:rest]] += 1
    return tuple(int(b) + 1 for b in base)


#: Rows of the guard constraints the QP's workspace holds at once (``DenseQp(rows=...)``;
#: at most 7 are active at once on the twin's circles; more fall back to all rows).
QP_ROWS = 12


def lag_matrix(h: float, tau: float, p: int) -> tuple[np.ndarray, np.ndarray]:
    """The exact ZOH first-order lag of a held input over ``p`` grid steps of ``h``.

    With ``x_{k+1} = w_k + (x_k - w_k) e`` (``e = exp(-h/tau)``), the mean of ``x`` over step
    ``k`` is ``x_bar_k = w_k + (x_k - w_k) rho`` (``rho = (1 - e) tau / h``).

    Returns
    -------
    Gam : ndarray (p, p)
        ``x_bar = free x_0 + Gam w`` (lower triangular).
    free : ndarray (p,)
        ``rho e^k``. With ``tau = 0``: ``Gam = I`` and ``free = 0``.
    """
    if tau <= 0:
        return np.eye(p), np.zeros(p)
    e = math.exp(-h / tau)
    rho = (-math.expm1(-h / tau)) * tau / h
    k = np.arange(p)
    d = k[:, None] - k[None, :]  # k - l
    Gam = np.where(d > 0, rho * (1.0 - e) * e ** np.maximum(d - 1, 0), 0.0)
    Gam[k, k] = 1.0 - rho
    return Gam, rho * e ** k


class _Chain:
    """Exact bilinear thermal prediction of 3 channels along a linearisation point, with
    its Jacobians in the heater and fan moves (module docstring)."""

    def __init__(self, h: float, ambient: float, p: int, N: int, gains: np.ndarray,
                 mix: np.ndarray, Gam: np.ndarray, free: np.ndarray, E1: np.ndarray) -> None:
        self.h, self.ambient, self.p, self.N = h, ambient, p, N
        self.gains, self.mix = gains, mix  # (3,), (3, nf)
        self.Gam, self.free = Gam, free
        self.GamE = Gam @ E1  # d w_bar / d w moves (p, N)
        self.E1 = E1
        self._tril = np.tril(np.ones((p, p)))[None, :, :]
        self._gm = gains[:, None] * mix  # (3, nf)

    def run(self, lam: np.ndarray, cth: np.ndarray, T0: np.ndarray, g0: np.ndarray,
            P: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Temperatures at stages 1..p (p, 3), ``dT/dP moves`` (3, p, N: own channel) and
        ``dT/dw moves`` (p, 3, N, nf) at stage inputs ``P`` (p, 3), ``W`` (p, nf)."""
        wbar = self.free[:, None] * g0[None, :] + self.Gam @ W
        np.clip(wbar, 0.0, 1.0, out=wbar)
        mu = 1.0 + self.gains[:, None] * (self.mix @ wbar.T)  # (3, p): channel first
        r = (self.h * lam / cth)[:, None]
        la = -r * mu
        a = np.exp(la)
        lm = lam[:, None] * mu
        b = -np.expm1(la) / lm
        S = np.cumsum(la, axis=1)
        L = np.exp(S[:, :, None] - S[:, None, :])  # (i, r, j): prod of a_{j+1..r}
        L *= self._tril
        dT0 = np.asarray(T0, float) - self.ambient
        Pt = P.T
        dT = np.exp(S) * dT0[:, None] + (L @ (b * Pt)[:, :, None])[:, :, 0]  # (3, p)
        dT_start = np.concatenate([dT0[:, None], dT[:, :-1]], axis=1)
        da = -r * a
        db = (r * a * lm - (1.0 - a) * lam[:, None]) / (lm * lm)
        c = da * dT_start + db * Pt  # d T_{j+1} / d mu_j, (3, p)
        KP = (L * b[:, None, :]) @ self.E1  # (3, p, N)
        Kmu = (L * c[:, None, :]) @ self.GamE  # (3, p, N)
        KW = Kmu.transpose(1, 0, 2)[:, :, :, None] * self._gm[None, :, None, :]
        return self.ambient + dT.T, KP, KW


class FanNmpcController:
    """NMPC of heater powers and fan duties (module docstring).

    Parameters
    ----------
    model
        The controller's model, derived variant, with a ``[fan]`` section.
    config
        Settings (default :class:`FanNmpcConfig()`).
    dt
        Control period (s).
    failure
        Test hook: returning True for ``t`` makes that solve fail.
    compiled
        Build each step's QP in one CasADi call
        (:func:`~tcawrist.control.fan_ocp.fan_step_function`, generated C where a compiler
        is found) and run the estimator's compiled update (default); ``False`` runs the
        numpy reference (:meth:`_qp` with the numpy chains, the estimator's numpy update):
        the same plans to rounding (tested). ``"interpreted"``: the one call in CasADi's
        interpreter, no C compile (same numbers, slower).

    Attributes
    ----------
    preview_times : ndarray (p,)
        Offsets (s) of the stages at which the controller wants ``Reference.preview``.
    guard : FanGuard
        The controller's copy of the loop's guard (what it plans inside).
    """

    def __init__(self, model: WristModel, config: FanNmpcConfig | None = None,
                 dt: float = 0.1, *, failure: Callable[[float], bool] | None = None,
                 compiled: bool | str = True) -> None:
        check_model(model)
        fan = FanModel.of(model.params)
        if fan is None:
            raise ValueError(f"FanNmpcController: parameter set {model.params.name!r} has no "
                             f"[fan] section; use NmpcController")
        if not dt > 0:
            raise ValueError(f"FanNmpcController: dt must be > 0 s, got {dt}")
        if compiled not in (True, False, "interpreted"):
            raise ValueError(f"FanNmpcController: compiled must be True, False or "
                             f"'interpreted', got {compiled!r}")
        cfg = config or FanNmpcConfig()
        self.model, self.config, self.dt, self.fan = model, cfg, float(dt), fan
        self.compiled = compiled
        self.failure = failure
        self.nf = nf = fan.count
        p, N, h = cfg.prediction_steps, cfg.control_steps, cfg.grid_step(model.params)
        self.p, self.N, self.h = p, N, h
        self.horizon_s = h * p
        params = model.params
        self.thermal = ThermalStep.of(params, h)
        self.max_power = np.full(3, params.max_power_W if cfg.max_power_W is None
                                 else float(cfg.max_power_W))
        self.max_duty = np.ones(nf)
        t_max = (params.supply.max_temperature_C if cfg.max_temperature_C is None
                 else float(cfg.max_temperature_C))
        self.temperature_limit = t_max - cfg.guard_margin_K
        # the loop's guard, mirrored
        g = cfg.guard_conductance_scale
        self.guard = FanGuard(params, self.dt, 0.0, g, g, credit=cfg.guard_credit,
                              spin_up_factor=cfg.guard_spin_up_factor)
        self.estimator = FanThermalEkf(
            model, self.dt, process_std_K=cfg.ekf_process_std_K,
            measurement_std_deg=cfg.ekf_measurement_std_deg,
            estimate_thermal_mass=cfg.adaptive, conductance_std=0.35, thermal_mass_std=0.35,
            conductance_rate_std=0.004, thermal_mass_rate_std=0.004,
            compiled=compiled is not False)
        # move blocking and the fans' lags over the grid
        blocks = cfg.move_blocks
        #: first stage of each move
        self.move_starts = np.concatenate([[0], np.cumsum(blocks[:-1])]).astype(int)
        E1 = np.zeros((p, N))
        E1[np.arange(p), np.searchsorted(self.move_starts, np.arange(p), side="right") - 1] = 1
        self.E1 = E1
        gains, mix = fan.channel_gains, fan.mixing
        Gam, free = lag_matrix(h, fan.spin_up_s, p)
        Gam_g, free_g = lag_matrix(h, fan.spin_up_s * cfg.guard_spin_up_factor, p)
        self._model_chain = _Chain(h, self.thermal.ambient, p, N, gains, mix, Gam, free, E1)
        self._guard_chain = _Chain(h, self.thermal.ambient, p, N, cfg.guard_credit * gains,
                                   mix, Gam_g, free_g, E1)
        self._guard_lam = self.thermal.lam * g
        self._guard_cth = self.thermal.c_th * g
        # cost: x = [P moves (N x 3) row-major, w moves (N x nf) row-major]
        nP, nW = 3 * N, nf * N
        self.n = nP + nW
        DP = np.eye(nP) - np.eye(nP, k=-3)
        DW = np.eye(nW) - np.eye(nW, k=-nf)
        EP = np.kron(E1, np.eye(3))
        EW = np.kron(E1, np.eye(nf))
        Rb = np.tile(np.asarray(cfg.r_weight, float), N)
        Sb = np.tile(np.asarray(cfg.s_weight, float), p)
        H = np.zeros((self.n, self.n))
        H[:nP, :nP] = 2 * (DP.T @ (Rb[:, None] * DP) + EP.T @ (Sb[:, None] * EP))
        H[nP:, nP:] = 2 * (cfg.fan_rate_weight * DW.T @ DW + cfg.fan_weight * EW.T @ EW)
        self.H_reg = H
        D = np.zeros((self.n, self.n))
        D[:nP, :nP], D[nP:, nP:] = DP, DW
        Rall = np.concatenate([Rb, np.full(nW, cfg.fan_rate_weight)])
        self._DRt = D.T * Rall[None, :]  # D' diag(R): the gradient of the first variation
        self._w_rows = np.tile(cfg.angle_unit.scale * np.sqrt(np.asarray(cfg.q_weight, float)),
                               p)
        self._static = BufferedFunction(static_function(p))
        self._static1 = BufferedFunction(static_function(1))
        self._p_vec = np.asarray(model.p, float)
        # few of the guard rows are ever active: at most QP_ROWS of them in the workspace
        self.qp = DenseQp(self.n, 3 * p, cfg.qp_solver, rows=QP_ROWS)
        self._lbx = np.zeros(self.n)
        self.preview_times = h * np.arange(1, p + 1)
        self.realtime = False
        self._time_bound: float | None = None
        self._shift_rows: dict[float, np.ndarray] = {}
        if compiled is not False:
            self._init_step(fan_step_function(p, N, nf, compiled is True))
        self._set_bounds()
        self.reset()

    def _set_bounds(self) -> None:
        w_max = self.max_duty ** self.fan.exponent
        self._ubx = np.concatenate([np.tile(self.max_power, self.N), np.tile(w_max, self.N)])
        self._u_max = np.concatenate([self.max_power, w_max])  # a move's upper bounds
        self._u_cap = np.concatenate([self.max_power, np.ones(self.nf)])
        self.qp.set_constant(np.zeros((self.qp.m, self.n)), self._lbx, self._ubx)
        if self.compiled is not False:
            self._load_guard()

    def _load_guard(self) -> None:
        """The guard copy's constants into the one call's buffer (again when its thermal
        step or limits change)."""
        g = self.guard
        th = g.thermal
        gc = self._in["guard"]
        gc[0:3], gc[3:6], gc[6:9] = th.lam, th.c_th, th.a
        gc[9:15] = (th.ambient, th.h, g.credit, g._rise, g._mean_w, g.t_max - g.margin_K)
        gc[15:18] = g.p_max[:3]
        gc[18:21] = g.fan.channel_gains
        gc[21] = g.fan.exponent
        self._guard_thermal = th

    def __repr__(self) -> str:
        c = self.config
        return (f"FanNmpcController({self.model!r}, fans={self.nf}, h={self.h:.3g} s, "
                f"p={c.prediction_steps}, N={c.control_steps})")

    # ------------------------------------------------------------------ loop hooks
    def attach(self, spec: PlantSpec) -> None:
        """Plan within the plant's limits (heater powers, fan duties); wall-clock budget only
        in real time."""
        if spec.n_fans != self.nf or spec.n_heaters != 3:
            raise ValueError(f"FanNmpcController: the plant has {spec.n_heaters} heaters and "
                             f"{spec.n_fans} fans, the model 3 and {self.nf}")
        lim = np.asarray(spec.max_power_W, float)
        self.max_power = np.minimum(self.max_power, lim[:3])
        self.max_duty = np.minimum(1.0, lim[3:])
        self.guard.set_power_limits(lim)
        self._set_bounds()
        self.realtime = bool(spec.realtime)

    def applied(self, u: np.ndarray) -> None:
        """What the plant applied in the period just commanded (heater W, fan duties)."""
        self._u_sent = np.array(u, dtype=float).reshape(3 + self.nf)

    def seed_temperatures(self, temperatures: np.ndarray) -> None:
        """Start the estimate (and the guard copy) from ``temperatures`` (°C)."""
        self.estimator.reset(np.asarray(temperatures, float))
        self.guard.reset(np.asarray(temperatures, float))
        self._relax_copy()

    def guard_time_scale(self) -> float | None:
        """The bound given to :meth:`set_guard_time_scale`, which the loop hands to its
        guard every period; None (the default): the guard's own model."""
        return self._time_bound

    def set_guard_time_scale(self, time_scale: float | None) -> None:
        """Relax the guard by a known upper bound on the plant's still-air thermal time
        constant relative to the model's (e.g. from an identification of the rig), as
        :meth:`~tcawrist.control.safety.ThermalGuard.set_time_scale` does: the loop's guard
        (through :meth:`guard_time_scale`), the controller's copy and the guard the plan
        stays inside alike; the fans stay credited at ``guard_credit``. The bound must hold
        for the plant (the guard's safety rests on it); ``None`` returns to the guard's own
        model. Kept over :meth:`reset`. Between steps: the copy advances the period just
        applied with its previous model first, as the loop's guard did."""
        self._time_bound = None if time_scale is None else float(time_scale)
        g = self.guard
        if not g.time_scale_changes(self._time_bound):
            return
        if self._u_sent is not None and not self._copy_advanced:
            g.advance(self._u_sent)  # the period the loop's guard advanced with its old model
            self._copy_advanced = True
        self._relax_copy()

    def _relax_copy(self) -> None:
        """The copy of the guard and the planned guard at :meth:`guard_time_scale`."""
        self.guard.set_time_scale(self._time_bound)
        self._guard_lam = self.thermal.lam * self.guard.active_conductance_scale
        if self.compiled is not False:
            self._in["lam_g"][:] = self._guard_lam

    def reset(self) -> None:
        """Forget the plan, the estimates and the last input."""
        self.estimator.reset()
        self.guard.reset()
        self._copy_advanced = False
        self._relax_copy()
        self._plan: np.ndarray | None = None  # moves (N x (3 + nf)): P then w
        self._plan_t = 0.0
        self._u_sent: np.ndarray | None = None
        self._residual = np.zeros(2)
        self._bias = np.zeros(2)

    def shifted_plan(self, t: float) -> np.ndarray | None:
        """The last plan's moves (N x (3 + nf); heaters W, fan gain fractions) at the stages
        of a horizon starting at ``t``, or None."""
        if self._plan is None:
            return None
        h = self.h
        elapsed = t - self._plan_t
        if elapsed < -1e-9 or elapsed >= self.horizon_s:
            return None
        # a function of elapsed alone, which takes few distinct values in a loop of fixed
        # period (remembered, at most 256 of them)
        rows = self._shift_rows.get(elapsed)
        if rows is None:
            idx = np.floor((elapsed + h * self.move_starts) / h + 1e-9).astype(int)
            rows = np.searchsorted(self.move_starts, idx, side="right") - 1
            if len(self._shift_rows) >= 256:
                self._shift_rows.clear()
            self._shift_rows[elapsed] = rows
        return self._plan[rows]

    # ------------------------------------------------------------------ the QP
    def _jacobian(self, KP: np.ndarray, KW: np.ndarray) -> np.ndarray:
        """``dT/dU`` (p, 3, n) from the chain's per-channel heater and fan Jacobians."""
        p, N, nf = self.p, self.N, self.nf
        JP = np.zeros((p, 3, N, 3))
        idx = np.arange(3)
        JP[:, idx, :, idx] = KP
        return np.concatenate([JP.reshape(p, 3, 3 * N), KW.reshape(p, 3, N * nf)], axis=2)

    def _reference(self, reference: Reference) -> np.ndarray:
        p = self.p
        if reference.preview is None:
            th, ph = reference.theta, reference.phi
            return np.tile([th * math.cos(ph), th * math.sin(ph)], (p, 1))
        pv = np.asarray(reference.preview, dtype=float)  # its shape checked by __call__
        return np.column_stack([pv[:, 0] * np.cos(pv[:, 1]), pv[:, 0] * np.sin(pv[:, 1])])

    def _qp(self, T0: np.ndarray, g0: np.ndarray, Tg0: np.ndarray, gg0: np.ndarray,
            U: np.ndarray, ref: np.ndarray, u_prev: np.ndarray, bias: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """H, g, A, ub_a of the QP linearised at the moves ``U`` (N x (3 + nf)), and the
        predicted temperatures and cost there."""
        p, N, nf = self.p, self.N, self.nf
        Uf = np.concatenate([U[:, :3].ravel(), U[:, 3:].ravel()])
        s = self.estimator.conductance_scale
        m = self.estimator.thermal_mass_scale
        UP, UW = self.E1 @ U[:, :3], self.E1 @ U[:, 3:]  # stage inputs
        T, KP, KW = self._model_chain.run(s * self.thermal.lam, m * self.thermal.c_th, T0,
                                          g0, UP, UW)
        Tg, KPg, KWg = self._guard_chain.run(self._guard_lam, self._guard_cth, Tg0, gg0, UP,
                                             UW)
        J_T = self._jacobian(KP, KW)  # dT/dU; heater moves act on their own channel only
        Ag = self._jacobian(KPg, KWg).reshape(3 * p, self.n)
        _, z, dz = self._static(T.T, self._p_vec)
        z = z.T + bias
        Cz = dz.reshape(2, p, 3).transpose(1, 0, 2)
        Jz = np.matmul(Cz, J_T).reshape(2 * p, self.n)
        J = self._w_rows[:, None] * Jz
        e = self._w_rows * (z - ref).ravel()
        r0 = e - J @ Uf
        H = 2 * (J.T @ J) + self.H_reg
        dprev = np.zeros(self.n)
        dprev[:3] = u_prev[:3]
        dprev[3 * N:3 * N + nf] = u_prev[3:]
        grad = 2 * (J.T @ r0) - 2 * self._DRt @ dprev
        # guard temperatures: Tg + Ag (x - Uf) <= limit, relaxed to the zero-heating point
        base = Ag @ Uf
        rhs = self.temperature_limit - Tg.ravel() + base
        at_zero = base - Ag[:, :3 * N] @ Uf[:3 * N]  # heaters off, fans as planned
        ub = np.maximum(rhs, at_zero + 1e-9)
        cost = float(e @ e)
        return H, grad, Ag, ub, T, cost

    # ------------------------------------------------------------------ one call
    def _init_step(self, f: ca.Function) -> None:
        """Buffers of :func:`~tcawrist.control.fan_ocp.fan_step_function` (the constants of
        the parameter set and configuration set once)."""
        p, N, nf, cfg = self.p, self.N, self.nf, self.config
        k = self._step = BufferedFunction(f)
        flat = {name: a.reshape(-1, order="F") for name, a in zip(FAN_STEP_INPUTS, k.inputs,
                                                                   strict=True)}
        self._in = flat
        self._in_pv = flat["preview"].reshape(p, 2)
        self._in_UP = flat["U"][:3 * N].reshape(N, 3)
        self._in_UW = flat["U"][3 * N:].reshape(N, nf)
        ins = dict(zip(FAN_STEP_INPUTS, k.inputs, strict=True))
        assert len(GUARD_CONSTANTS) == flat["guard"].size
        ins["mix"][...] = self.fan.mixing
        ins["gm"][...] = self._model_chain._gm
        ins["gm_g"][...] = self._guard_chain._gm
        flat["lam_g"][:] = self._guard_lam
        flat["cth_g"][:] = self._guard_cth
        model, guard = self._model_chain, self._guard_chain
        ins["stages"][...] = np.vstack([model.free, guard.free, self.E1.T, model.GamE.T,
                                        guard.GamE.T])
        alpha = (self.dt / (cfg.output_bias_time_s + self.dt) if cfg.output_bias_time_s > 0
                 else 0.0)
        flat["consts"][:] = (self.thermal.ambient, self.h, self.temperature_limit, alpha)
        flat["w"][:] = self._w_rows[:2]
        flat["r"][:] = (*cfg.r_weight, cfg.fan_rate_weight)
        flat["p"][:] = self._p_vec
        out = dict(zip(FAN_STEP_OUTPUTS, k.outputs, strict=True))
        self._out_J = out["J"]
        self._out_g = out["g"][:, 0]
        self._out_A = out["A_T"].reshape(-1, order="F").reshape(3 * p, self.n)
        self._out_ub = out["ub"][:, 0]
        self._out_T = out["T"].reshape(-1, order="F").reshape(p, 3)
        self._out_cost = out["cost"]
        self._out_bias = out["bias"][:, 0]
        self._out_res = out["residual_next"][:, 0]
        self._out_Tg = out["Tg"][:, 0]
        self._out_sb = out["sb"][:, 0]
        self._out_limit = out["limit"][:, 0]
        self._H = np.zeros((self.n, self.n))

    def _load_step(self, T0: np.ndarray, g0: np.ndarray, u_sent: np.ndarray | None,
                   U: np.ndarray, reference: Reference, measurement: tuple[float, float],
                   offset: np.ndarray, u_prev: np.ndarray) -> None:
        """Copy one step's inputs (those of :meth:`_qp`, the disturbance filter's and the
        guard copy's, advanced by ``u_sent`` unless None) into the buffers of the one
        call."""
        ins = self._in
        g = self.guard
        if g.thermal is not self._guard_thermal:
            self._load_guard()
        ins["T0"][:] = T0
        ins["g0"][:] = g0
        ins["Tg_prev"][:] = g.temperatures
        ins["sb_prev"][:] = g.fan_speed_bound
        if u_sent is None:
            ins["guard"][22] = 0.0
        else:
            ins["guard"][22] = 1.0
            ins["u_sent"][:] = u_sent
        self._in_UP[...] = U[:, :3]
        self._in_UW[...] = U[:, 3:]
        if reference.preview is None:
            self._in_pv[:, 0] = reference.theta
            self._in_pv[:, 1] = reference.phi
        else:
            self._in_pv[...] = reference.preview
        y = ins["y"]
        y[0], y[1] = measurement[0], measurement[1]
        ins["offset"][:] = offset
        ins["residual"][:] = self._residual
        ins["u_prev"][:] = u_prev
        ins["lam"][:] = self.estimator.conductance_scale * self.thermal.lam
        ins["cth"][:] = self.estimator.thermal_mass_scale * self.thermal.c_th

    def _step_qp(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                float]:
        """:meth:`_qp`'s numbers from one call on the inputs in the buffers (views of
        buffers that the next call overwrites)."""
        self._step.evaluate()
        J, H = self._out_J, self._H
        np.matmul(J.T, J, out=H)
        H *= 2.0
        H += self.H_reg
        return H, self._out_g, self._out_A, self._out_ub, self._out_T, float(
            self._out_cost[0, 0])

    # ------------------------------------------------------------------ one step
    def __call__(self, t: float, measurement: tuple[float, float],
                 reference: Reference) -> StepRecord:
        """Heater powers (W) and fan duties for the period starting at ``t``."""
        start = time.perf_counter()
        cfg = self.config
        fast = self.compiled is not False
        p, N = self.p, self.N
        if reference.preview is not None and np.shape(reference.preview) != (p, 2):
            raise ValueError(f"FanNmpcController: Reference.preview must have shape ({p}, 2),"
                             f" got {np.shape(reference.preview)}")
        u_sent = self._u_sent
        if self._copy_advanced:  # by set_guard_time_scale
            self._copy_advanced = False
            u_guard = None
        elif u_sent is not None and not (fast and all(map(math.isfinite, u_sent.tolist()))):
            self.guard.advance(u_sent)  # numpy (the one call advances finite inputs)
            u_guard = None
        else:
            u_guard = u_sent
        est = self.estimator
        T = est.update(u_sent, measurement)
        mexp = self.fan.exponent
        if u_sent is None:
            u_prev = np.zeros(3 + self.nf)
        else:
            u_prev = u_sent.copy()
            u_prev[3:] = np.minimum(np.maximum(u_prev[3:], 0.0), 1.0) ** mexp
        warm = self.shifted_plan(t)
        U = np.tile(u_prev, (N, 1)) if warm is None else warm
        fan_speeds = est.fan_speeds
        g0 = np.minimum(np.maximum(fan_speeds, 0.0), 1.0) ** mexp
        offset = est.output_offset
        if fast:  # the disturbance filter, the guard copy and the first QP: one call
            self._load_step(T, g0, u_guard, U, reference, measurement, offset, u_prev)
            data = self._step_qp()
            self._residual = self._out_res.copy()
            self._bias = self._out_bias.copy()
            self.guard.temperatures = self._out_Tg.copy()
            self.guard.fan_speed_bound = self._out_sb.copy()
            limit = self._out_limit.copy()
        else:
            gg0 = np.minimum(np.maximum(self.guard.fan_speed_bound, 0.0), 1.0) ** mexp
            Tg0 = self.guard.temperatures
            ref = self._reference(reference)
            th_m, ph_m = float(measurement[0]), float(measurement[1])
            z_meas = np.array([th_m * math.cos(ph_m), th_m * math.sin(ph_m)])
            z_model = self._static1(T, self._p_vec)[1].ravel()
            if cfg.output_bias_time_s > 0:
                alpha = self.dt / (cfg.output_bias_time_s + self.dt)
                self._residual += alpha * (z_meas - z_model - offset - self._residual)
            self._bias = offset + self._residual
        # (fresh arrays each step, never changed in place: kept without copies)
        extra: dict = {"temperatures_C": T, "bias_rad": self._bias, "fan_speeds": fan_speeds}
        nP = 3 * N
        try:
            if self.failure is not None and self.failure(t):
                raise QpError("injected failure")
            for it in range(1, cfg.sqp_iterations + 1):  # noqa: B007
                if fast:
                    if it > 1:  # the next linearisation point, the other inputs as they were
                        self._in_UP[...] = U[:, :3]
                        self._in_UW[...] = U[:, 3:]
                        data = self._step_qp()
                    H, grad, A, ub, Tpred, cost = data
                    x0 = self._in["U"]
                else:
                    H, grad, A, ub, Tpred, cost = self._qp(T, g0, Tg0, gg0, U, ref, u_prev,
                                                           self._bias)
                    x0 = np.concatenate([U[:, :3].ravel(), U[:, 3:].ravel()])
                self.qp.set_matrix(A)
                x = self.qp.solve(H, grad, None, ub, None, None, x0).x
                new = np.empty_like(U)
                new[:, :3] = x[:nP].reshape(N, 3)
                new[:, 3:] = x[nP:].reshape(N, self.nf)
                if it == cfg.sqp_iterations:
                    U = new
                    break
                step = float(np.max(np.abs(new - U)))
                U = new
                if step < cfg.sqp_tolerance or (
                        self.realtime and time.perf_counter() - start > cfg.timeout_s):
                    break
            if self.realtime and time.perf_counter() - start > cfg.timeout_s:
                raise TimeoutError(f"solve exceeded timeout_s = {cfg.timeout_s:g} s")
            U = np.minimum(np.maximum(U, 0.0), self._u_max)  # = np.clip, faster
            self._plan, self._plan_t = U, t
            move = U[0].copy()
            status = Status.OK
            extra["predicted_temperatures_C"] = Tpred.copy() if fast else Tpred
            extra["cost"] = cost
            iterations = it
        except Exception as exc:  # noqa: BLE001 -- a controller must never crash the loop
            extra["error"] = f"{type(exc).__name__}: {exc}"
            iterations = 0
            shifted = self.shifted_plan(t)
            if shifted is None:
                status = Status.FALLBACK_ZERO
                move = np.concatenate([np.zeros(3), self._u_max[3:]])
            else:
                status, move = Status.FALLBACK_SHIFTED, shifted[0].copy()
        if not all(map(math.isfinite, move.tolist())):
            status = Status.FALLBACK_ZERO
            move = np.concatenate([np.zeros(3), self._u_max[3:]])
        # heaters in [0, min(P_max, the guard's bound)], the duty w^(1/m) in [0, max duty]
        u = np.minimum(np.maximum(move, 0.0), self._u_cap)
        u[:3] = np.minimum(u[:3], limit if fast else self.guard.limit())
        u[3:] = np.minimum(u[3:] ** (1.0 / mexp), self.max_duty)
        self._u_sent = u
        return StepRecord(u=u, status=status, solve_time_s=time.perf_counter() - start,
                          iterations=iterations, extra=extra)
