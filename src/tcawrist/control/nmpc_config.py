"""Settings of the NMPC (the problem description, separate from the solver)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

__all__ = ["NmpcConfig", "AngleUnit", "EstimatorKind", "QpSolver"]


class AngleUnit(StrEnum):
    """Unit of the tracking error that ``Q`` weights."""

    DEG = "deg"
    RAD = "rad"

    @property
    def scale(self) -> float:
        """Multiplier from radians to this unit."""
        return 180.0 / math.pi if self is AngleUnit.DEG else 1.0


class EstimatorKind(StrEnum):
    """Where the NMPC's temperatures come from."""

    OPEN_LOOP = "open_loop"  #: Eq. (1) propagated with the powers sent (the paper)
    EKF = "ekf"  #: extended Kalman filter on the IMU pose through the static model
    #: the EKF plus a thermal-mass scale: learns tau and c/lambda while it runs, and the
    #: NMPC predicts with what it learned (docs/robust_control.md)
    ADAPTIVE = "adaptive"


class QpSolver(StrEnum):
    """QP solver of each SQP iteration (see :mod:`tcawrist.control.nmpc_qp`)."""

    DAQP = "daqp"  #: dual active set, dense, the ``daqp`` package, workspace kept (default)
    QPOASES = "qpoases"  #: online active set (dense mode), through CasADi's conic interface
    CASADI_DAQP = "casadi_daqp"  #: DAQP through CasADi's conic interface, rebuilt per call


@dataclass(frozen=True)
class NmpcConfig:
    """Settings of :class:`~tcawrist.control.nmpc.NmpcController`.

    Attributes
    ----------
    step_s
        Prediction grid step ``h`` (s); a multiple of the control period is not required.
    prediction_steps
        Prediction horizon ``p`` (steps).
    control_steps
        Control horizon ``N <= p`` (steps); the input is held after it.
    q_weight
        ``Q`` on the top-view tracking error ``theta (cos phi, sin phi)`` in ``angle_unit``.
    r_weight
        ``R`` on the input variation between grid steps (W^-2).
    s_weight
        ``S`` on the input magnitude (W^-2), at every prediction step.
    angle_unit
        Unit of the tracking error (degrees by default: ``Q = 25`` then prices 1° like 10 W
        of ``S``).
    max_power_W
        Upper input bound; ``None``: the parameter set's ``V^2 / R``.
    max_temperature_C
        Temperature bound inside the OCP; ``None``: the parameter set's supply limit.
    guard_conductance_scale
        The thermal guard's conductance scale (``ThermalGuard.for_model_error``: ``1 - e``):
        the OCP keeps its predicted temperatures where that guard lets the power through,
        ``T_amb + (T_max - T_amb) min(1, g / s)`` with ``s`` the conductance scale the
        estimator learned (1 without one).
    sqp_iterations
        SQP iterations per control step: 1 = real-time iteration (RTI).
    sqp_tolerance
        Stop SQP early when the step's largest change is below this (W).
    timeout_s
        Wall-clock budget of one solve; after it no further SQP iteration is started and
        a QP that ends later is discarded (fallback to the shifted previous plan).
    estimator
        Temperature estimate fed to the OCP.
    output_bias_time_s
        Time constant (s) of the low-pass filter of the output disturbance (measured minus
        predicted top view), added to the predictions over the horizon; 0 disables it.
    ekf_process_std_K
        EKF: temperature process noise (K per sqrt(s)).
    ekf_measurement_std_deg
        EKF: top-view measurement noise (deg), including the unmodelled vibration.
    qp_solver
        QP solver.
    """

    step_s: float = 1.0
    prediction_steps: int = 30
    control_steps: int = 10
    q_weight: tuple[float, float] = (25.0, 25.0)
    r_weight: tuple[float, float, float] = (2.0, 2.0, 2.0)
    s_weight: tuple[float, float, float] = (0.25, 0.25, 0.25)
    angle_unit: AngleUnit = AngleUnit.DEG
    max_power_W: float | None = None  # noqa: N815
    max_temperature_C: float | None = None  # noqa: N815
    guard_conductance_scale: float = 1.0
    sqp_iterations: int = 1
    sqp_tolerance: float = 1e-4
    timeout_s: float = 0.05
    estimator: EstimatorKind = EstimatorKind.OPEN_LOOP
    output_bias_time_s: float = 2.0
    ekf_process_std_K: float = 0.05  # noqa: N815
    ekf_measurement_std_deg: float = 0.1
    qp_solver: QpSolver = QpSolver.DAQP

    def __post_init__(self) -> None:
        object.__setattr__(self, "angle_unit", AngleUnit(self.angle_unit))
        object.__setattr__(self, "estimator", EstimatorKind(self.estimator))
        object.__setattr__(self, "qp_solver", QpSolver(self.qp_solver))
        if not self.step_s > 0:
            raise ValueError(f"NmpcConfig.step_s must be > 0 s, got {self.step_s}")
        if self.prediction_steps < 1:
            raise ValueError(f"NmpcConfig.prediction_steps must be >= 1, got "
                             f"{self.prediction_steps}")
        if not 1 <= self.control_steps <= self.prediction_steps:
            raise ValueError("NmpcConfig.control_steps must be in [1, prediction_steps], got "
                             f"N = {self.control_steps}, p = {self.prediction_steps}")
        for name, n in (("q_weight", 2), ("r_weight", 3), ("s_weight", 3)):
            w = getattr(self, name)
            if len(w) != n or any(not v >= 0 for v in w):
                raise ValueError(f"NmpcConfig.{name} must be {n} weights >= 0, got {w!r}")
        if self.max_power_W is not None and not self.max_power_W > 0:
            raise ValueError(f"NmpcConfig.max_power_W must be > 0 W, got {self.max_power_W}")
        if not 0 < self.guard_conductance_scale <= 1:
            raise ValueError(f"NmpcConfig.guard_conductance_scale must be in (0, 1], got "
                             f"{self.guard_conductance_scale}")
        if self.sqp_iterations < 1:
            raise ValueError(f"NmpcConfig.sqp_iterations must be >= 1, got "
                             f"{self.sqp_iterations}")
        if not self.timeout_s > 0:
            raise ValueError(f"NmpcConfig.timeout_s must be > 0 s, got {self.timeout_s}")
        if self.output_bias_time_s < 0:
            raise ValueError("NmpcConfig.output_bias_time_s must be >= 0 s")
        if not (self.ekf_process_std_K > 0 and self.ekf_measurement_std_deg > 0):
            raise ValueError("NmpcConfig: EKF noise levels must be > 0")

    @property
    def horizon_s(self) -> float:
        """Prediction horizon (s)."""
        return self.step_s * self.prediction_steps
