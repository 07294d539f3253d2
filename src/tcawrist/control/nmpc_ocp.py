"""The NMPC's optimal control problem, multiple shooting condensed to a QP per SQP iteration.

Multiple shooting over the prediction grid has the states ``T_1..T_p`` and the moves
``u_0..u_{N-1}`` as variables, with the shooting constraints
``T_{k+1} = T_amb + a (T_k - T_amb) + b u_k`` (inputs held after ``N``). These constraints
are linear (the thermal model is discretised exactly), so eliminating the states
(condensing) is exact and leaves a problem in the moves only:
``T = T_free(T_0) + G U`` with a constant ``G``. The only nonlinearity is the static
output map ``z(T)``; each SQP iteration linearises it (Gauss-Newton) and solves

    min_U  1/2 U' H U + g' U   s.t.   0 <= U <= P_max,   G U <= T_max - T_free

with

* tracking ``sum_k || w (z(T_k) + d - r_k) ||^2`` (``w^2 = Q`` in degrees or radians,
  ``d`` the output disturbance, ``r_k`` the reference top view at stage ``k``),
* input variation ``sum_{j<N} || u_j - u_{j-1} ||_R^2`` (``u_{-1}`` = the last input sent),
* input magnitude ``sum_{k<p} || u_k ||_S^2``.

Where even zero power cannot keep a temperature below ``T_max`` (an estimate above it),
the bound becomes the zero-power response, so that the QP is always feasible.

Per control step the controller needs the QP of the current linearisation point. The
reference implementation is :meth:`CondensedOcp.qp` (numpy around the compiled pose
map); :meth:`CondensedOcp.step_qp` computes the same numbers in one compiled CasADi call
(:func:`step_function`: the output-disturbance filter, the free response, the predicted
temperatures, the pose map at every stage, the reference top view, the weighted Jacobian,
the gradient and the temperature bounds) followed by one BLAS product for the Hessian.
Both agree to rounding (tests/control/test_nmpc_step.py); the speed is in docs/nmpc.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from tcawrist.control.nmpc_config import NmpcConfig
from tcawrist.control.nmpc_model import (
    BufferedFunction,
    ThermalStep,
    check_model,
    static_function,
    static_symbolic,
)
from tcawrist.model.compiled import compile_functions
from tcawrist.model.wrist import WristModel

__all__ = [
    "condense", "CondensedOcp", "QpData", "StepQp", "step_function", "stage_gains"]


@dataclass
class QpData:
    """One SQP iteration's QP and the trajectory it was linearised at.

    Attributes
    ----------
    H, g
        Hessian (3N x 3N) and gradient (3N) of the QP in the moves ``U``.
    A, ub_a
        Temperature constraints ``A U <= ub_a`` (3p rows).
    temperatures
        Predicted temperatures (p x 3, °C) at the linearisation point.
    top_view
        Predicted top view ``theta (cos phi, sin phi)`` (p x 2, rad), disturbance included.
    cost
        Cost at the linearisation point.
    jacobian
        ``d top_view / d U`` at the linearisation point (2p x 3N, rad/W).
    """

    H: np.ndarray
    g: np.ndarray
    A: np.ndarray
    ub_a: np.ndarray
    temperatures: np.ndarray
    top_view: np.ndarray
    cost: float
    jacobian: np.ndarray


def condense(thermal: ThermalStep, p: int, N: int) -> tuple[np.ndarray, np.ndarray,
                                                               np.ndarray]:
    """Move blocking and the exact thermal prediction of ``m`` channels over ``p`` stages.

    Returns
    -------
    E : ndarray (m p, m N)
        Stage inputs ``u_0 .. u_{p-1}`` from the ``N`` moves (the last one held).
    G : ndarray (m p, m N)
        ``T_k - T_free,k = sum_{j<k} a^(k-1-j) b u_j`` (k = 1..p) from the moves.
    decay : ndarray (p, m)
        ``a^k`` (k = 1..p): the free response's decay per stage.
    """
    a, b = thermal.a, thermal.b
    m = a.size
    E = np.zeros((m * p, m * N))
    for k in range(p):
        j = min(k, N - 1)
        E[m * k:m * k + m, m * j:m * j + m] = np.eye(m)
    d = np.arange(p)[:, None] - np.arange(p)[None, :]  # k-1-j for row k-1, column j
    powers = np.stack([a ** k for k in range(p + 1)])  # a^k with integer k, as per element
    pw = np.where((d >= 0)[:, :, None], powers[np.maximum(d, 0)], 0.0)
    blocks = pw * b[None, None, :]  # (p, p, m): diagonal of block (k-1, j)
    Gam = np.zeros((p, m, p, m))
    idx = np.arange(m)
    Gam[:, idx, :, idx] = blocks.transpose(2, 0, 1)
    G = Gam.reshape(m * p, m * p) @ E
    return E, G, powers[1:]


#: inputs of :func:`step_function`, in this order
STEP_INPUTS = ("T0", "U", "preview", "y", "offset", "residual", "u_prev", "G", "Gd",
               "decay", "consts", "w", "r", "p")
#: outputs of :func:`step_function`, in this order
STEP_OUTPUTS = ("J", "g", "ub", "bias", "residual_next", "top_view", "error")


@cache
def step_function(p: int, N: int) -> ca.Function:
    """One control step's QP data in one compiled call (``p`` stages, ``N`` moves).

    Inputs (:data:`STEP_INPUTS`): temperatures now ``T0`` (3, °C); the linearisation
    point ``U`` (3 x N, column ``j`` = move ``j``, W); the reference ``preview`` (2 x p,
    rows ``theta``, ``phi`` in rad); the measured pose ``y = (theta, phi)``; the
    estimator's top-view ``offset`` and the filtered ``residual`` (2, rad); the last
    input sent ``u_prev`` (3, W); the prediction matrices ``G`` (3p x 3N), ``Gd`` (2p x
    3N: ``G[3k+i, 3j+i]`` in rows ``2k`` and ``2k+1``, :func:`stage_gains`) and ``decay``
    (3 x p, ``a^k``); ``consts = (T_amb, T_max, alpha)`` (alpha: the disturbance
    filter's gain per call, 0 = off); the weights ``w`` (``sqrt(Q)`` in the angle unit)
    and ``r`` (``R``); the model's parameter vector ``p``.

    Outputs (:data:`STEP_OUTPUTS`), the quantities of :meth:`CondensedOcp.qp`: the
    weighted Jacobian ``J`` (2p x 3N) whose ``2 J'J`` is the tracking part of the
    Hessian; the gradient ``g`` (3N); the temperature rows' bounds ``ub`` (3 x p:
    ``max(T_max - T_free, 0)``); the disturbance ``bias = offset + residual_next`` with
    ``residual_next = residual + alpha (z_meas - z(T0) - offset - residual)``; the
    predicted ``top_view`` (2 x p, bias included); the weighted tracking ``error`` (2p)
    (``J`` is ``w d top_view / dU``).

    Compiled once per ``(p, N)`` and cached (:func:`tcawrist.model.compiled
    .compile_functions`); every model quantity is an input, so that one library serves
    every parameter set and the adaptive estimator's rescaled ``G``.
    """
    f1 = static_symbolic()
    fp = f1.map(p, [False, True], [False, False, False], {})
    T0 = ca.MX.sym("T0", 3)
    U = ca.MX.sym("U", 3, N)
    pv = ca.MX.sym("preview", 2, p)
    y = ca.MX.sym("y", 2)
    off = ca.MX.sym("offset", 2)
    res = ca.MX.sym("residual", 2)
    up = ca.MX.sym("u_prev", 3)
    G = ca.MX.sym("G", 3 * p, 3 * N)
    Gd = ca.MX.sym("Gd", 2 * p, 3 * N)
    decay = ca.MX.sym("decay", 3, p)
    c = ca.MX.sym("consts", 3)
    w = ca.MX.sym("w", 2)
    r = ca.MX.sym("r", 3)
    par = ca.MX.sym("p", f1.size1_in(1))
    ta, t_max, alpha = c[0], c[1], c[2]
    # output disturbance: measured minus modelled top view now, low-pass filtered
    z0 = f1(T0, par)[1]
    z_meas = ca.vertcat(y[0] * ca.cos(y[1]), y[0] * ca.sin(y[1]))
    res_new = ca.if_else(alpha > 0, res + alpha * (z_meas - z0 - off - res), res)
    bias = off + res_new
    # condensed prediction: free response plus the moves' part
    t_free = ta + decay * ca.repmat(T0 - ta, 1, p)
    T = t_free + ca.reshape(ca.mtimes(G, ca.vec(U)), 3, p)
    _, z, dz = fp(T, par)
    zb = z + ca.repmat(bias, 1, p)
    ref = ca.vertcat(pv[0, :] * ca.cos(pv[1, :]), pv[0, :] * ca.sin(pv[1, :]))
    e = ca.vec(ca.repmat(w, 1, p) * (zb - ref))
    # d z_k / d u_j = (d z_k / d T_k) G_kj with G_kj diagonal (a TCA's temperature
    # depends on its own moves only): row (k, r), column (j, i) is dz[r, 3k+i] G[3k+i, 3j+i]
    blocks = ca.reshape(dz, 6, p)  # column k: stage k's 2x3 Jacobian, column-major
    per_channel = ca.horzcat(*[ca.vec(blocks[2 * i:2 * i + 2, :]) for i in range(3)])
    J = ca.repmat(ca.repmat(w, p, 3) * per_channel, 1, N) * Gd  # w_r dz[r, 3k+i] G_kj
    r0 = e - ca.mtimes(J, ca.vec(U))
    g = 2 * ca.mtimes(r0.T, J).T - ca.vertcat(2 * (r * up), ca.MX.zeros(3 * N - 3))
    ub = ca.fmax(t_max - t_free, 0)
    f = ca.Function(f"nmpc_step_p{p}_n{N}",
                    [T0, U, pv, y, off, res, up, G, Gd, decay, c, w, r, par],
                    [J, g, ub, bias, res_new, zb, e], list(STEP_INPUTS),
                    list(STEP_OUTPUTS))
    return compile_functions(f"tcawrist_{f.name()}", [f], flags=("-O2",))[f.name()]


def stage_gains(G: np.ndarray, p: int, N: int) -> np.ndarray:
    """``G[3k+i, 3j+i]`` (the gain of move ``j`` of TCA ``i`` on its temperature at stage
    ``k+1``) in rows ``2k`` and ``2k+1`` and column ``3j+i``: (2p x 3N), the factor of
    the pose Jacobian in :func:`step_function`."""
    diag = np.einsum("kiji->kji", np.asarray(G, float).reshape(p, 3, N, 3))  # (p, N, 3)
    return np.broadcast_to(diag[:, None], (p, 2, N, 3)).reshape(2 * p, 3 * N).copy()


@dataclass(slots=True)
class StepQp:
    """One step's QP from :meth:`CondensedOcp.step_qp`.

    Every array is a view of a buffer that the next call overwrites: copy what you keep.

    Attributes
    ----------
    H, g
        Hessian (3N x 3N) and gradient (3N) of the QP in the moves.
    ub_a
        Bounds of the temperature rows ``G U <= ub_a`` (3p).
    bias
        Output disturbance used (2, rad): the estimator's offset plus ``residual``.
    residual
        The disturbance filter's new state (2, rad).
    top_view
        Predicted top view at the linearisation point (p x 2, rad), bias included.
    J
        Weighted Jacobian ``w d top_view / d U`` (2p x 3N; ``w`` per row, ``w_x, w_y``
        alternating), so that ``H = 2 J'J + const``.
    error
        Weighted tracking error ``w (top_view - r)`` (2p).
    """

    H: np.ndarray
    g: np.ndarray
    ub_a: np.ndarray
    bias: np.ndarray
    residual: np.ndarray
    top_view: np.ndarray
    J: np.ndarray
    error: np.ndarray


class CondensedOcp:
    """The condensed OCP of one model and configuration (matrices built once).

    Parameters
    ----------
    model
        The controller's model (derived variant).
    config
        NMPC settings.
    """

    def __init__(self, model: WristModel, config: NmpcConfig) -> None:
        check_model(model)
        self.model, self.config = model, config
        self.p, self.N = config.prediction_steps, config.control_steps
        self.thermal = ThermalStep.of(model.params, config.step_s)
        self.max_power = (model.params.max_power_W if config.max_power_W is None
                          else float(config.max_power_W))
        self.temperature_limit = (model.params.supply.max_temperature_C
                                  if config.max_temperature_C is None
                                  else float(config.max_temperature_C))
        #: the guard's conductance scale now (``config.guard_conductance_scale``, relaxed by a
        #: learned time-constant bound: :meth:`set_guard_scale`)
        self.guard_scale = float(config.guard_conductance_scale)
        self.max_temperature = self.limit_for_conductance(1.0)
        p, N = self.p, self.N
        self.scales = (1.0, 1.0)
        self._condense(self.thermal)
        # input variation and magnitude
        D = np.eye(3 * N) - np.eye(3 * N, k=-3)
        Rb = np.tile(np.asarray(config.r_weight, float), N)
        Sb = np.tile(np.asarray(config.s_weight, float), p)
        self.D, self.Rb = D, Rb
        E = self.E
        self.H_rs = 2 * (D.T @ (Rb[:, None] * D) + E.T @ (Sb[:, None] * E))
        self.Sb_moves = E.T @ Sb  # per-move S weight summed over held stages
        self.w = config.angle_unit.scale * np.sqrt(np.asarray(config.q_weight, float))
        self._w_rows = np.tile(self.w, p)
        self._static = BufferedFunction(static_function(p))
        self._static1 = BufferedFunction(static_function(1))
        self._p_vec = np.asarray(model.p, float)
        self._init_step()

    def _condense(self, thermal: ThermalStep) -> None:
        """Build the input-to-temperature matrices of a thermal step."""
        self.E, self.G, self.decay = condense(thermal, self.p, self.N)
        self.G3 = self.G.reshape(self.p, thermal.lam.size, -1)

    def limit_for_conductance(self, conductance: float, guard_scale: float | None = None
                              ) -> float:
        """Temperature bound of the OCP (°C) when the model's conductance is scaled by
        ``conductance`` and the guard's by ``guard_scale`` (default: the one in use,
        :attr:`guard_scale`)."""
        t_amb = self.thermal.ambient
        g = self.guard_scale if guard_scale is None else float(guard_scale)
        return t_amb + (self.temperature_limit - t_amb) * min(1.0, g / conductance)

    def set_guard_scale(self, guard_scale: float) -> None:
        """Plan inside a guard whose conductance scale is now ``guard_scale``."""
        if guard_scale != self.guard_scale:
            self.guard_scale = float(guard_scale)
            self.max_temperature = self.limit_for_conductance(self.scales[0])

    def set_thermal_scales(self, conductance: float, thermal_mass: float) -> bool:
        """Predict with ``lambda -> conductance lambda`` and ``C_th -> thermal_mass C_th``.

        Rebuilds the condensed matrices (about a millisecond) when either scale moved by
        more than 1 % since the last rebuild; returns whether it did (then the QP's
        constant part must be set again).
        """
        s0, m0 = self.scales
        if abs(conductance / s0 - 1) < 0.01 and abs(thermal_mass / m0 - 1) < 0.01:
            return False
        base = ThermalStep.of(self.model.params, self.config.step_s)
        self.thermal = ThermalStep(base.lam * conductance, base.c_th * thermal_mass,
                                   base.ambient, base.h)
        self._condense(self.thermal)
        self.scales = (float(conductance), float(thermal_mass))
        self.max_temperature = self.limit_for_conductance(conductance)
        return True

    # ------------------------------------------------------------------ pieces
    def free_response(self, T0: np.ndarray) -> np.ndarray:
        """Zero-power temperatures at stages 1..p (p x 3, °C)."""
        Ta = self.thermal.ambient
        return Ta + self.decay * (np.asarray(T0, float) - Ta)

    def temperatures(self, T0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predicted temperatures at stages 1..p (p x 3) under the moves ``U`` (N x 3)."""
        return self.free_response(T0) + (self.G @ np.ravel(U)).reshape(self.p, 3)

    def static(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Top view (p x 2, rad) and its Jacobians (p x 2 x 3) at stage temperatures."""
        _, z, dz = self._static(np.asarray(T, float).T, self._p_vec)
        z = z.T.copy()
        dz = dz.reshape(2, self.p, 3).transpose(1, 0, 2).copy()
        return z, dz

    def top_view_of(self, T: np.ndarray) -> np.ndarray:
        """Static top view (2, rad) of one temperature triple (°C)."""
        return self._static1(T, self._p_vec)[1].ravel().copy()

    def stage_inputs(self, U: np.ndarray) -> np.ndarray:
        """Inputs at stages 0..p-1 (p x 3) of the moves ``U`` (N x 3)."""
        U = np.asarray(U, float).reshape(self.N, 3)
        idx = np.minimum(np.arange(self.p), self.N - 1)
        return U[idx]

    # ------------------------------------------------------------------ one step
    def _init_step(self) -> None:
        """Buffers of :func:`step_function` (constant inputs set once)."""
        p, N = self.p, self.N
        k = self._step = BufferedFunction(step_function(p, N))
        i = {name: n for n, name in enumerate(STEP_INPUTS)}
        o = {name: n for n, name in enumerate(STEP_OUTPUTS)}
        flat = [a.reshape(-1, order="F") for a in k.inputs]  # views, (p, m) C-order rows
        self._in_T0, self._in_U, self._in_y = flat[i["T0"]], flat[i["U"]], flat[i["y"]]
        self._in_pv = flat[i["preview"]].reshape(p, 2)
        self._in_off, self._in_res = flat[i["offset"]], flat[i["residual"]]
        self._in_up, self._consts = flat[i["u_prev"]], flat[i["consts"]]
        self._in_G, self._in_Gd = k.inputs[i["G"]], k.inputs[i["Gd"]]
        self._in_decay = k.inputs[i["decay"]]
        flat[i["w"]][:] = self.w
        flat[i["r"]][:] = np.asarray(self.config.r_weight, float)
        flat[i["p"]][:] = self._p_vec
        out = k.outputs
        self._step_result = StepQp(
            H=np.zeros((3 * N, 3 * N)), g=out[o["g"]].reshape(-1, order="F"),
            ub_a=out[o["ub"]].reshape(-1, order="F"),
            bias=out[o["bias"]].reshape(-1, order="F"),
            residual=out[o["residual_next"]].reshape(-1, order="F"),
            top_view=out[o["top_view"]].reshape(-1, order="F").reshape(p, 2),
            J=out[o["J"]], error=out[o["error"]].reshape(-1, order="F"))
        self._step_G: np.ndarray | None = None  # the G whose data the buffers hold

    def step_qp(self, T0: np.ndarray, U: np.ndarray, preview: np.ndarray | tuple[float, float],
                measurement: tuple[float, float], offset: np.ndarray, residual: np.ndarray,
                alpha: float, u_prev: np.ndarray) -> StepQp:
        """The QP of :meth:`qp` and the output disturbance, in one compiled call.

        Parameters
        ----------
        T0
            Temperatures now (°C).
        U
            Linearisation point: moves (N x 3, W).
        preview
            Reference ``(theta, phi)`` at stages 1..p (p x 2, rad), or one pair held.
        measurement
            Measured ``(theta, phi)`` now (rad).
        offset
            The estimator's top-view offset (2, rad; zeros without one).
        residual
            The disturbance filter's state (2, rad) before this step.
        alpha
            The filter's gain ``dt / (tau + dt)``; 0 keeps ``residual``.
        u_prev
            Last input sent (W).

        Returns
        -------
        StepQp
            ``H``, ``g``, ``ub_a`` as :meth:`qp` returns them at ``bias =
            offset + new residual`` (to rounding), the new residual, and the prediction;
            views of buffers reused by the next call.
        """
        if self._step_G is not self.G:  # built once, again after set_thermal_scales
            self._in_G[...] = self.G
            self._in_Gd[...] = stage_gains(self.G, self.p, self.N)
            self._in_decay[...] = self.decay.T
            self._consts[0] = self.thermal.ambient
            self._step_G = self.G
        self._consts[1] = self.max_temperature
        self._consts[2] = alpha
        self._in_T0[:] = T0
        self._in_pv[...] = preview
        self._in_y[0] = measurement[0]
        self._in_y[1] = measurement[1]
        self._in_off[:] = offset
        self._in_res[:] = residual
        self._in_up[:] = u_prev
        return self.relinearise(U)

    def relinearise(self, U: np.ndarray) -> StepQp:
        """:meth:`step_qp` again with the same inputs at the moves ``U`` (N x 3): the next
        SQP iteration."""
        self._in_U[:] = np.ravel(U)
        self._step.evaluate()
        out = self._step_result
        J, H = out.J, out.H
        np.matmul(J.T, J, out=H)
        H *= 2.0
        H += self.H_rs
        return out

    def cost_of(self, error: np.ndarray, U: np.ndarray, u_prev: np.ndarray) -> float:
        """Cost of the weighted tracking ``error`` (2p) and the moves ``U`` (N x 3)."""
        Uf = np.ravel(U)
        dprev = np.zeros(3 * self.N)
        dprev[:3] = u_prev
        du = self.D @ Uf - dprev
        return float(error @ error + du @ (self.Rb * du) + Uf @ (self.Sb_moves * Uf))

    # ------------------------------------------------------------------ the QP
    def qp(self, T0: np.ndarray, U: np.ndarray, ref: np.ndarray, u_prev: np.ndarray,
           bias: np.ndarray) -> QpData:
        """The Gauss-Newton QP linearised at the moves ``U``.

        Parameters
        ----------
        T0
            Temperatures now (°C).
        U
            Linearisation point: moves (N x 3, W).
        ref
            Reference top view at stages 1..p (p x 2, rad).
        u_prev
            Last input sent (W).
        bias
            Output disturbance added to the predicted top view (2, rad).
        """
        Uf = np.ravel(U)
        T_free = self.free_response(T0)
        T = T_free + (self.G @ Uf).reshape(self.p, 3)
        z, C = self.static(T)
        z = z + bias
        e = self.w * (z - ref)  # (p, 2)
        Jz = np.matmul(C, self.G3).reshape(2 * self.p, 3 * self.N)
        J = self._w_rows[:, None] * Jz
        r0 = e.ravel() - J @ Uf
        H = 2 * (J.T @ J) + self.H_rs
        dprev = np.zeros(3 * self.N)
        dprev[:3] = u_prev
        g = 2 * (J.T @ r0) - 2 * self.D.T @ (self.Rb * dprev)
        cost = self.cost_of(e.ravel(), Uf, u_prev)
        ub = np.maximum(self.max_temperature - T_free, 0.0).ravel()
        return QpData(H=H, g=g, A=self.G, ub_a=ub, temperatures=T, top_view=z, cost=cost,
                      jacobian=Jz)

    def cost(self, T0: np.ndarray, U: np.ndarray, ref: np.ndarray, u_prev: np.ndarray,
             bias: np.ndarray) -> float:
        """Exact (not linearised) cost of the moves ``U``."""
        Uf = np.ravel(U)
        z, _ = self.static(self.temperatures(T0, U))
        e = self.w * (z + bias - ref)
        return self.cost_of(e.ravel(), Uf, u_prev)
