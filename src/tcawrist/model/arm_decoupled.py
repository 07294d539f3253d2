"""A per-module decoupled arm model, and the coupling's effect measured against the full one.

The decoupled model is what per-module control assumes: each module is an isolated wrist
on a fixed, upright (or hanging) base that carries everything above it as one point load
on its end plate axis, at the straight arm's centre of mass of that load. It ignores

* the tilt of the module's base (gravity turns with the modules below),
* the lever arm of the load when the modules above bend,
* the inertia of the load beyond a point mass, and the reaction forces of the moving
  modules above (dynamic coupling).

Its module poses are chained through the exact kinematics to give a tip position.
:func:`coupling_effect` reports the decoupled model's error against the coupled one on
static poses and on a test trajectory (docs/arm.md).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcawrist.arm_params import ArmParams
from tcawrist.model.arm import ArmIntegrator, ArmModel, Method

__all__ = ["CouplingReport", "DecoupledArm", "coupling_effect", "lumped_loads",
           "probe_powers", "trajectory_errors"]


def lumped_loads(arm: ArmParams) -> list[tuple[float, float]]:
    """``(mass_kg, height_m)`` that each module carries above its end plate, straight arm.

    The mass is everything above module *i*'s end plate (the next modules' bases, TCAs,
    plates, links, mounted masses and the tip payload); the height is that mass's centre
    above the plate, with each link's centre at the middle of its module.
    """
    n = arm.n_modules
    z_plate = np.cumsum([m.wrist.geometry.plate_distance_m for m in arm.modules])
    out = []
    for i in range(n):
        ms, zs = [], []
        for j in range(i + 1, n):
            m = arm.modules[j]
            w = m.wrist
            z0, z1 = z_plate[j - 1], z_plate[j]
            half_tca = 1.5 * m.count_per_side * m.tca_mass_kg
            ms += [m.base_mass_kg + half_tca, w.mass.plate_mass_kg + m.mounted_mass_kg
                   + half_tca, w.mass.payload_kg, 3 * w.mass.link_mass_kg]
            zs += [z0, z1, z1 + w.mass.payload_offset_m, 0.5 * (z0 + z1)]
        ms.append(arm.payload_kg)
        zs.append(z_plate[-1] + arm.payload_offset_m)
        M = float(sum(ms))
        h = float(np.dot(ms, zs) / M) - z_plate[i] if M > 0 else 0.0
        out.append((M, max(h, 0.0)))
    return out


class DecoupledArm:
    """N isolated one-module models, each carrying its lumped load.

    Parameters
    ----------
    arm
        The arm whose modules are decoupled.
    """

    def __init__(self, arm: ArmParams) -> None:
        self.arm = arm
        self.n = arm.n_modules
        self.coupled_kinematics = ArmModel(arm)
        self.modules = []
        for m, (mass, h) in zip(arm.modules, lumped_loads(arm), strict=True):
            one = dataclasses.replace(arm, name=f"{arm.name}-module", modules=(m,),
                                      payload_kg=mass, payload_offset_m=h)
            self.modules.append(ArmModel(one))

    def static_equilibrium(self, T: Any) -> np.ndarray:
        """Each module's static pose under its own load at temperatures T (3N) -> q (2N)."""
        T = np.asarray(T, dtype=float)
        return np.concatenate([m.static_equilibrium(T[3 * i:3 * i + 3])
                               for i, m in enumerate(self.modules)])

    def simulate(self, x0: Any, U: Any, dt: float = 0.1, method: Method | str = Method.RK4,
                 substeps: int = 40) -> np.ndarray:
        """States (n, 7N) of the decoupled modules, in the arm's state layout."""
        x0, U = np.asarray(x0, dtype=float), np.atleast_2d(np.asarray(U, dtype=float))
        n = self.n
        parts = []
        for i, m in enumerate(self.modules):
            xi0 = np.concatenate([x0[2 * i:2 * i + 2], x0[2 * n + 2 * i:2 * n + 2 * i + 2],
                                  x0[4 * n + 3 * i:4 * n + 3 * i + 3]])
            parts.append(ArmIntegrator(m, dt, method, substeps).run(xi0, U[:, 3 * i:3 * i + 3]))
        X = np.zeros((U.shape[0], 7 * n))
        for i, Xi in enumerate(parts):
            X[:, 2 * i:2 * i + 2] = Xi[:, 0:2]
            X[:, 2 * n + 2 * i:2 * n + 2 * i + 2] = Xi[:, 2:4]
            X[:, 4 * n + 3 * i:4 * n + 3 * i + 3] = Xi[:, 4:7]
        return X

    def tip_position(self, q: Any) -> np.ndarray:
        """Tip from the module poses through the exact chain kinematics (m)."""
        return self.coupled_kinematics.tip_position(q)


def probe_powers(n_modules: int, duration_s: float, dt: float = 0.1, amplitude_W: float = 1.0,
                period_s: float = 60.0) -> np.ndarray:
    """A test input: in each module, three sines 120° apart (as the paper's EXP#4).

    Module *i*'s sines lag module 1's by ``i * 90°`` and their amplitude is scaled by the
    module's position so every module moves; powers are ``A (1 + sin) / 2 >= 0``.
    """
    t = np.arange(int(round(duration_s / dt))) * dt
    U = np.zeros((t.size, 3 * n_modules))
    for i in range(n_modules):
        for j in range(3):
            ph = 2 * math.pi * (j / 3 + i / 4)
            U[:, 3 * i + j] = amplitude_W * 0.5 * (1 + np.sin(2 * math.pi * t / period_s + ph))
    return U


def _angle_err(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * (a - b))))


def trajectory_errors(model: ArmModel, Xa: np.ndarray, Xb: np.ndarray) -> dict[str, Any]:
    """Differences between two state trajectories of the same arm.

    Returns per-module bending-angle RMSE / max (deg), bending-direction max where both
    bends exceed 0.5° (deg), and tip-position RMSE / max (mm).
    """
    pa, pb = model.module_poses(Xa), model.module_poses(Xb)
    dth = np.degrees(np.abs(pa[..., 0] - pb[..., 0]))
    both = (np.degrees(pa[..., 0]) > 0.5) & (np.degrees(pb[..., 0]) > 0.5)
    dph = np.where(both, np.degrees(_angle_err(pa[..., 1], pb[..., 1])), 0.0)
    tips_a = np.array([model.tip_position(x) for x in Xa])
    tips_b = np.array([model.tip_position(x) for x in Xb])
    d = 1e3 * np.linalg.norm(tips_a - tips_b, axis=-1)
    return {
        "theta_rmse_deg": np.sqrt(np.mean(dth**2, axis=0)).tolist(),
        "theta_max_deg": dth.max(axis=0).tolist(),
        "phi_max_deg": dph.max(axis=0).tolist(),
        "tip_rmse_mm": float(np.sqrt(np.mean(d**2))),
        "tip_max_mm": float(d.max()),
        "tip_travel_mm": float(1e3 * np.ptp(tips_a, axis=0).max()),
    }


@dataclass(frozen=True)
class CouplingReport:
    """The decoupled model's error against the coupled one.

    Attributes
    ----------
    static
        Over the static test poses: per-module max bending-angle error (deg) and the
        tip error RMSE / max (mm).
    dynamic
        Over the test trajectory: :func:`trajectory_errors` of decoupled vs coupled.
    """

    static: dict[str, Any]
    dynamic: dict[str, Any]


def coupling_effect(arm: ArmParams, duration_s: float = 120.0, dt: float = 0.1,
                    amplitude_W: float | None = None, heat_K: tuple[float, ...] = (30, 60, 90),
                    method: Method | str = Method.RK4) -> CouplingReport:
    """Measure how far a decoupled per-module model is from the coupled arm.

    Parameters
    ----------
    arm
        The arm.
    duration_s, dt
        Length and period of the test trajectory (:func:`probe_powers`).
    amplitude_W
        Peak power of the test sines (default: half of each module's channel ``P_max``
        of its single-TCA count, i.e. the mini's 2.96 W / 2 with one TCA per side).
    heat_K
        Static test poses: for each module in turn and each of its TCAs, that TCA heated
        by each of these amounts (the others at ambient), and all modules' TCA 1 together.
    method
        Integrator for both models.
    """
    coupled = ArmModel(arm)
    dec = DecoupledArm(arm)
    n = arm.n_modules
    # ------------------------------------------------ static poses
    Ts = []
    for dT in heat_K:
        for i in range(n):
            for j in range(3):
                T = coupled.ambient_C.copy()
                T[3 * i + j] += dT
                Ts.append(T)
        T = coupled.ambient_C.copy()
        T[0::3] += dT
        Ts.append(T)
    qc = np.array([coupled.static_equilibrium(T) for T in Ts])
    qd = np.array([dec.static_equilibrium(T) for T in Ts])
    st = trajectory_errors(coupled, qc, qd)
    static = {"theta_max_deg": st["theta_max_deg"], "tip_rmse_mm": st["tip_rmse_mm"],
              "tip_max_mm": st["tip_max_mm"], "poses": len(Ts)}
    # ------------------------------------------------ test trajectory
    if amplitude_W is None:
        amplitude_W = 0.5 * min(m.wrist.max_power_W / m.count_per_side for m in arm.modules)
    U = probe_powers(n, duration_s, dt, amplitude_W)
    for i, m in enumerate(arm.modules):  # the same temperatures in every module: P ~ n
        U[:, 3 * i:3 * i + 3] *= m.count_per_side
    x0 = coupled.rest_state()
    Xc = ArmIntegrator(coupled, dt, method).run(x0, U)
    Xd = dec.simulate(x0, U, dt, method)
    return CouplingReport(static=static, dynamic=trajectory_errors(coupled, Xc, Xd))
