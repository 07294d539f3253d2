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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tcawrist.control.nmpc_config import NmpcConfig
from tcawrist.control.nmpc_model import (
    BufferedFunction,
    ThermalStep,
    check_model,
    static_function,
)
from tcawrist.model.wrist import WristModel

__all__ = [
    "condense", "CondensedOcp", "QpData"]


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
        du = self.D @ Uf - dprev
        cost = float(e.ravel() @ e.ravel() + du @ (self.Rb * du) + Uf @ (self.Sb_moves * Uf))
        ub = np.maximum(self.max_temperature - T_free, 0.0).ravel()
        return QpData(H=H, g=g, A=self.G, ub_a=ub, temperatures=T, top_view=z, cost=cost,
                      jacobian=Jz)

    def cost(self, T0: np.ndarray, U: np.ndarray, ref: np.ndarray, u_prev: np.ndarray,
             bias: np.ndarray) -> float:
        """Exact (not linearised) cost of the moves ``U``."""
        Uf = np.ravel(U)
        z, _ = self.static(self.temperatures(T0, U))
        e = self.w * (z + bias - ref)
        dprev = np.zeros(3 * self.N)
        dprev[:3] = u_prev
        du = self.D @ Uf - dprev
        return float(e.ravel() @ e.ravel() + du @ (self.Rb * du) + Uf @ (self.Sb_moves * Uf))
