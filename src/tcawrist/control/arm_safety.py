"""The thermal guard of an arm: the wrist's :class:`ThermalGuard` over 3N channels.

Each module's three channels get that module's lumped thermal constants (its TCA count per
side: ``n lambda``, ``n C_th``) and its ``P_max``; the exact ZOH step and the power bound
are :class:`tcawrist.model.thermal.ThermalStep`'s, as for the wrist. ``T_max`` is the
lowest of the modules' supply limits.
"""

from __future__ import annotations

import numpy as np

from tcawrist.arm_params import ArmParams
from tcawrist.control.safety import ThermalGuard
from tcawrist.model.thermal import ThermalStep

__all__ = ["ArmThermalGuard", "arm_thermal_step"]


def arm_thermal_step(arm: ArmParams, h: float, conductance_scale: float = 1.0,
                     thermal_mass_scale: float = 1.0) -> ThermalStep:
    """The exact ZOH thermal step of every channel of an arm (3N, module-major).

    Raises
    ------
    ValueError
        Modules at different ambient temperatures (one ambient per arm).
    """
    steps = [ThermalStep.of(m.wrist, h) for m in arm.modules]
    amb = {s.ambient for s in steps}
    if len(amb) != 1:
        raise ValueError(f"arm {arm.name!r}: modules at different ambient temperatures "
                         f"{sorted(amb)}")
    return ThermalStep(np.concatenate([s.lam for s in steps]) * conductance_scale,
                       np.concatenate([s.c_th for s in steps]) * thermal_mass_scale,
                       steps[0].ambient, float(h))


class ArmThermalGuard(ThermalGuard):
    """:class:`~tcawrist.control.safety.ThermalGuard` of an arm (3N channels).

    Parameters
    ----------
    arm
        The controller's arm parameters.
    dt, margin_K, conductance_scale, thermal_mass_scale
        As for :class:`~tcawrist.control.safety.ThermalGuard`.
    """

    def __init__(self, arm: ArmParams, dt: float = 0.1, margin_K: float = 0.0,
                 conductance_scale: float = 1.0, thermal_mass_scale: float = 1.0) -> None:
        first = arm.modules[0].wrist
        super().__init__(first, dt, margin_K, conductance_scale, thermal_mass_scale,
                         nominal=arm_thermal_step(arm, dt))
        self.t_max = min(m.wrist.supply.max_temperature_C for m in arm.modules)
        if not margin_K < self.t_max - self.t_amb:
            raise ValueError(f"ArmThermalGuard: margin_K must be below T_max - T_amb, got "
                             f"{margin_K}")
        self.p_max = np.repeat([m.wrist.max_power_W for m in arm.modules], 3)
        self.temperatures = np.full(self.n, self.t_amb)
        self.clipped = np.zeros(self.n, dtype=bool)
        self.clip_count = 0
