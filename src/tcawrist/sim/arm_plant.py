"""`ArmPlant`: the simulated multi-segment arm behind the plant interface of the loop.

The arm's coupled model (:class:`tcawrist.model.arm.ArmModel`) integrated over control
periods by :class:`tcawrist.model.arm.ArmIntegrator`, with one IMU per module
(:class:`tcawrist.sim.sensors.ImuSensor`, the wrist's error model) on that module's end
plate, reading the module's pose relative to its own base plate as the wrist's IMU-relative
pose does.

Interface (:mod:`tcawrist.interfaces`): ``spec`` with ``n_modules = N`` and
``n_channels = 3N`` (module-major: module 1's three TCAs first), ``reset``, ``apply``,
``advance``, ``t`` and ``state``.

``state`` is the arm's *polar* state, the wrist's layout generalised to N modules::

    [theta_1, phi_1, ..., theta_N, phi_N, dtheta_1, dphi_1, ..., dtheta_N, dphi_N, T_1..T_3N]

(rad, rad/s, °C): for N = 1 it is exactly the wrist's ``[theta, phi, dtheta, dphi, T1, T2,
T3]``. :func:`arm_polar_state` and :func:`arm_internal_state` convert between it and the
model's tilt state ``[q, dq, T]``.
"""

from __future__ import annotations

import math

import numpy as np

from tcawrist.interfaces import PlantSpec
from tcawrist.model.arm import ArmIntegrator, ArmModel, Method
from tcawrist.model.wrist import polar_to_tilt_state, tilt_to_polar_state
from tcawrist.sim.sensors import ImuModel, ImuSensor

__all__ = ["ArmPlant", "arm_polar_state", "arm_internal_state"]


def _per_module(a: np.ndarray, n: int) -> np.ndarray:
    """``[pose (2N), rate (2N)]`` -> rows ``[a, b, da, db]`` per module (N, 4)."""
    return np.concatenate([a[:2 * n].reshape(n, 2), a[2 * n:4 * n].reshape(n, 2)], axis=1)


def _stacked(rows: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([rows[:, :2].ravel(), rows[:, 2:4].ravel()])


def arm_polar_state(model: ArmModel, x: np.ndarray) -> np.ndarray:
    """Polar arm state (see the module docstring) of the model's tilt state ``[q, dq, T]``.

    Each module converts exactly as the wrist does
    (:func:`tcawrist.model.wrist.tilt_to_polar_state`: ``phi = dphi = 0`` when straight).
    """
    n = model.n
    x = np.asarray(x, float)
    rows = tilt_to_polar_state(_per_module(x, n))
    return np.concatenate([_stacked(rows, n), x[4 * n:]])


def arm_internal_state(model: ArmModel, xp: np.ndarray) -> np.ndarray:
    """Tilt state ``[q, dq, T]`` of a polar arm state (inverse of :func:`arm_polar_state`)."""
    n = model.n
    xp = np.asarray(xp, float)
    if xp.shape != (7 * n,):
        raise ValueError(f"an arm state of {n} modules has {7 * n} entries, got {xp.shape}")
    rows = polar_to_tilt_state(_per_module(xp, n))
    return np.concatenate([_stacked(rows, n), xp[4 * n:]])


class ArmPlant:
    """An arm model integrated in time with an IMU on every module.

    Parameters
    ----------
    model
        The plant's arm model (for a digital twin: modules with ``[twin]`` spreads,
        different from the controller's).
    dt
        Control period (s).
    method, substeps
        Integrator (:class:`~tcawrist.model.arm.ArmIntegrator`; RK4 with 40 substeps by
        default: the arm is not stiff and this is 2-4 times faster than CVODES).
    imu
        IMU error model of every module (default: perfect); a sequence gives one per module.
    seed
        Seed of the IMU noise; module ``i`` uses ``seed + i``.
    max_power_W
        Largest power per channel (W; default each module's ``V^2 / (R / n)``).
    """

    def __init__(self, model: ArmModel, dt: float = 0.1, method: Method | str = Method.RK4,
                 substeps: int = 40, imu: ImuModel | list[ImuModel] | None = None,
                 seed: int = 0, max_power_W: float | np.ndarray | None = None) -> None:
        self.model, self.dt = model, float(dt)
        self.n = model.n
        self.integrator = ArmIntegrator(model, self.dt, method, substeps)
        imus = list(imu) if isinstance(imu, list | tuple) else [imu] * self.n
        if len(imus) != self.n:
            raise ValueError(f"ArmPlant: {len(imus)} IMU models for {self.n} modules")
        self.seed = int(seed)
        self.sensors = [ImuSensor(m, self.seed + i) for i, m in enumerate(imus)]
        p_max = np.repeat([m.wrist.max_power_W for m in model.params.modules], 3)
        if max_power_W is not None:
            p_max = np.minimum(p_max, np.broadcast_to(np.asarray(max_power_W, float),
                                                      p_max.shape))
        self.spec = PlantSpec(dt=self.dt, n_modules=self.n, n_channels=3 * self.n,
                              max_power_W=p_max)
        self._p_max = self.spec.max_power_W
        self.t = 0.0
        self._x = model.rest_state()
        self._u = np.zeros(3 * self.n)

    @property
    def x_internal(self) -> np.ndarray:
        """The model's tilt state ``[q, dq, T]`` (a copy)."""
        return self._x.copy()

    @property
    def state(self) -> np.ndarray:
        """True polar arm state (see the module docstring), 7N entries."""
        return arm_polar_state(self.model, self._x)

    def _measure(self) -> np.ndarray:
        poses = self.model.module_poses(self._x)
        out = np.empty(2 * self.n)
        for i, s in enumerate(self.sensors):
            out[2 * i:2 * i + 2] = s.measure(float(poses[i, 0]), float(poses[i, 1]))
        return out

    def reset(self, x0: np.ndarray | None = None) -> np.ndarray:
        """Set the true polar state (default: straight at rest, ambient) and the clock to 0."""
        self._x = (self.model.rest_state() if x0 is None
                   else arm_internal_state(self.model, np.asarray(x0, float)))
        self.t = 0.0
        self._u = np.zeros(3 * self.n)
        for i, s in enumerate(self.sensors):
            s.reset(self.seed + i)
        return self._measure()

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Hold ``u`` (W, 3N) over the coming period; returns it clipped to ``[0, P_max]``."""
        u = np.asarray(u, dtype=float)
        if u.shape != (3 * self.n,) or not all(map(math.isfinite, u.tolist())):
            raise ValueError(f"u must be {3 * self.n} finite powers in W, got {u!r}")
        self._u = np.minimum(np.maximum(u, 0.0), self._p_max)
        return self._u.copy()

    def advance(self) -> np.ndarray:
        """Integrate one period under the applied powers; return the IMU readings (2N)."""
        self._x = self.integrator.step(self._x, self._u)
        self.t += self.dt
        return self._measure()

    def step(self, u: np.ndarray) -> np.ndarray:
        """:meth:`apply` then :meth:`advance`."""
        self.apply(u)
        return self.advance()

    def settled_state(self) -> np.ndarray:
        """Polar state at rest at the static equilibrium with every TCA at ambient.

        A twin with stiffness spreads does not rest straight; a rig sits here before a run.
        """
        m = self.model
        q = m.static_equilibrium(m.ambient_C)
        x = np.concatenate([q, np.zeros(2 * self.n), m.ambient_C])
        return arm_polar_state(m, x)
