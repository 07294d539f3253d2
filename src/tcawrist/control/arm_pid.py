"""The arm's PID: the wrist's per-TCA PID applied to each module on its own IMU.

Section VI of the paper controls the arm "with PID only": each module runs the wrist's
baseline (:class:`tcawrist.control.pid.PidController`) on the error between its own
IMU-relative pose and its own reference pose, through its own inverse kinematics (TCA
lengths of the module's geometry), and saturates at its own ``P_max`` (a module with ``n``
TCAs per side has ``n`` times the single TCA's). Nothing couples the modules: gravity and
the motion of the other modules are disturbances to each.

:class:`ArmPid` is exactly that: N wrist controllers, one per module, each fed the module's
slice of the flat measurement and of the reference. A 1-module arm therefore reproduces the
wrist's PID bit for bit (test). ``gains`` may be one :class:`~tcawrist.control.pid.PidGains`
for every module (the paper's, or :meth:`PidGains.tuned() <tcawrist.control.pid.PidGains.tuned>`)
or one per module.

The paper's gains act on length errors in mm, with powers in W per channel: on a module
with ``n`` TCAs per side, the channel drives ``n`` TCAs, so the same gains give each TCA
``1/n`` of the wrist's power per mm. ``scale_gains_by_count`` (off by default, the paper's
reading) multiplies a module's gains by its count instead, i.e. the same power per TCA.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from tcawrist.arm_params import ArmParams
from tcawrist.control.base import Reference, Status, StepRecord
from tcawrist.control.pid import PidController, PidGains
from tcawrist.interfaces import PlantSpec
from tcawrist.model.wrist import WristModel

__all__ = ["ArmPid", "module_reference"]


def module_reference(reference: Reference, i: int) -> Reference:
    """Module ``i``'s :class:`Reference` of a multi-module one (scalars pass through)."""
    th, ph = np.asarray(reference.theta, float), np.asarray(reference.phi, float)
    prev = reference.preview
    if prev is not None and np.ndim(prev) == 3:
        prev = np.asarray(prev)[:, i, :]
    return Reference(float(th.reshape(-1)[i if th.size > 1 else 0]),
                     float(ph.reshape(-1)[i if ph.size > 1 else 0]), prev)


class ArmPid:
    """One wrist PID per module (see the module docstring).

    Parameters
    ----------
    arm
        The controller's arm parameters: each module's geometry and ``P_max``.
    gains
        One set for every module or one per module (default: the paper's).
    dt
        Control period (s).
    scale_gains_by_count
        Multiply each module's gains by its TCA count per side.
    """

    def __init__(self, arm: ArmParams, gains: PidGains | Sequence[PidGains] | None = None,
                 dt: float = 0.1, scale_gains_by_count: bool = False) -> None:
        self.arm = arm
        self.n = arm.n_modules
        gl = (list(gains) if isinstance(gains, Sequence) else [gains or PidGains()] * self.n)
        if len(gl) != self.n:
            raise ValueError(f"ArmPid: {len(gl)} gain sets for {self.n} modules")
        if scale_gains_by_count:
            gl = [dataclasses.replace(g, kp_W_per_mm=g.kp_W_per_mm * m.count_per_side,
                                      ki_W_per_mm_s=g.ki_W_per_mm_s * m.count_per_side,
                                      kd_W_s_per_mm=g.kd_W_s_per_mm * m.count_per_side)
                  for g, m in zip(gl, arm.modules, strict=True)]
        self.dt = float(dt)
        self.modules = [PidController(WristModel(m.wrist), g, dt)
                        for m, g in zip(arm.modules, gl, strict=True)]
        self.gains = tuple(gl)

    @property
    def model(self) -> Any:
        """Module 1's wrist model (what the loop's logs describe)."""
        return self.modules[0].model

    def attach(self, spec: PlantSpec) -> None:
        """Saturate each module at what the plant applies on its channels."""
        mp = np.asarray(spec.max_power_W, float).reshape(3 * self.n)
        for i, c in enumerate(self.modules):
            c.attach(dataclasses.replace(spec, n_modules=1, n_channels=3,
                                         max_power_W=mp[3 * i:3 * i + 3]))

    def reset(self) -> None:
        """Reset every module's PID."""
        for c in self.modules:
            c.reset()

    def __call__(self, t: float, measurement: Any, reference: Reference) -> StepRecord:
        """Powers (W, 3N) for the period starting at ``t``."""
        t0 = time.perf_counter()
        m = np.asarray(measurement, float).reshape(2 * self.n)
        u = np.empty(3 * self.n)
        err = np.empty(3 * self.n)
        for i, c in enumerate(self.modules):
            rec = c(t, (float(m[2 * i]), float(m[2 * i + 1])), module_reference(reference, i))
            u[3 * i:3 * i + 3] = rec.u
            err[3 * i:3 * i + 3] = rec.extra["error_mm"]
        return StepRecord(u=u, status=Status.OK, solve_time_s=time.perf_counter() - t0,
                          extra={"error_mm": err})
