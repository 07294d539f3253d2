"""The temperature EKF of a wrist with fans: fed the fan duties, so that a conductance that
moves on purpose is not mistaken for a model error (docs/fans.md).

:class:`FanThermalEkf` is :class:`~tcawrist.control.estimators.ThermalEkf` whose process
model is the exact step of Eq. (1) with the fan's conductance multiplier
``lambda_i -> s lambda_i (1 + g_i)`` held over each period
(:meth:`~tcawrist.model.thermal.ThermalStep.step_scaled_with`). ``g_i`` comes from the
model's fan law (:mod:`tcawrist.model.fan`) at the mean fan speed over the period, and the
speed follows the applied duties through the model's spin-up lag (exact ZOH). Everything
else — the measurement through the static pose map, the conductance and thermal-mass
scales ``s`` and ``m``, the pose offset — is the parent's: ``s`` and ``m`` now scale the
still-air constants under the known fan multiplier.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tcawrist.control.estimators import ThermalEkf
from tcawrist.model.fan import FanModel
from tcawrist.model.wrist import WristModel

__all__ = ["FanThermalEkf"]


class FanThermalEkf(ThermalEkf):
    """:class:`ThermalEkf` with the fan multiplier in its process model.

    Parameters
    ----------
    model
        The controller's model, with a ``[fan]`` section.
    dt
        Control period (s).
    **kwargs
        As :class:`~tcawrist.control.estimators.ThermalEkf`.

    Attributes
    ----------
    fan_speeds : ndarray (n_fans,)
        Estimated fan speeds (fraction of full), from the applied duties.
    multiplier : ndarray (3,)
        Conductance multiplier used in the last prediction.
    """

    def __init__(self, model: WristModel, dt: float = 0.1, **kwargs: Any) -> None:
        fan = FanModel.of(model.params)
        if fan is None:
            raise ValueError(f"FanThermalEkf: parameter set {model.params.name!r} has no "
                             f"[fan] section; use ThermalEkf")
        self.fan = fan
        self.n_fans = fan.count
        self.fan_speeds = np.zeros(self.n_fans)
        self.multiplier = np.ones(3)
        super().__init__(model, dt, **kwargs)

    def reset(self, temperatures: np.ndarray | None = None) -> None:
        """:meth:`ThermalEkf.reset`, the fans at rest."""
        super().reset(temperatures)
        self.fan_speeds = np.zeros(self.n_fans)
        self.multiplier = np.ones(3)

    def _predict(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State one period later under heater powers ``u`` and the fan multiplier."""
        s = float(x[self._is]) if self._is is not None else 1.0
        m = float(x[self._im]) if self._im is not None else 1.0
        xn = x.copy()
        xn[:3], d_s, d_m = self.thermal.step_scaled_with(x[:3], u, s, m, self.multiplier)
        F = self._I.copy()
        F[self._d3] = np.exp(self._rate * self.multiplier * (s / m))
        if self._is is not None:
            F[:3, self._is] = d_s
        if self._im is not None:
            F[:3, self._im] = d_m
        return xn, F

    def update(self, u_sent: np.ndarray | None, measurement: tuple[float, float]
               ) -> np.ndarray:
        """Predict with the applied heater powers and fan duties (``3 + n_fans`` values;
        3 values: fans off), then correct with the IMU reading."""
        if u_sent is None:
            return super().update(None, measurement)
        u = np.asarray(u_sent, float).ravel()
        duty = u[3:] if u.size > 3 else np.zeros(self.n_fans)
        if duty.size != self.n_fans:
            raise ValueError(f"FanThermalEkf: expected 3 powers and {self.n_fans} fan duties, "
                             f"got {u.size} values")
        self.fan_speeds, mean = self.fan.speed_step(self.fan_speeds, duty, self.dt)
        self.multiplier = self.fan.fan_multiplier(mean)
        return super().update(u[:3], measurement)
