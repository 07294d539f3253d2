"""`WristModel`: the numeric face of the symbolic model in :mod:`tcawrist.model.lagrangian`.

The public state is polar, ``x = [theta, phi, dtheta, dphi, T1, T2, T3]`` (rad, rad/s, °C),
with inputs ``u = [P1, P2, P3]`` (W). The default (derived) model integrates in the tilt
coordinates ``[tx, ty, dtx, dty, T1, T2, T3]`` and converts at the edges; the literal
published variant (``links="paper"`` or ``plate="paper"``) can only be written in polar
coordinates and integrates in them.

All compiled functions take the model constants as an input vector, so that one compiled
library serves every parameter set of a variant.

A parameter set with a ``[fan]`` section gives a model with fan inputs: ``u = [P1, P2, P3,
v1, ...]`` (``v`` the fan duties in [0, 1]) and, with a spin-up lag, the fan speeds as
states after the temperatures, ``x = [theta, phi, dtheta, dphi, T1, T2, T3, s1, ...]``
(docs/fans.md). Its compiled functions take ``p_full``: the model constants followed by
the fan constants.
"""

from __future__ import annotations

import platform
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from tcawrist.model import kinematics as kin
from tcawrist.model.compiled import compile_functions, compiler_available
from tcawrist.model.lagrangian import (
    Coords,
    FanLayout,
    Links,
    Plate,
    WristExpressions,
    build,
    fan_param_vector,
    param_vector,
    symbolic_constants,
)
from tcawrist.params import WristParams

__all__ = ["WristModel", "Variant", "polar_to_tilt_state", "tilt_to_polar_state",
           "period_function"]

N_X, N_U = 7, 3


@dataclass(frozen=True)
class Variant:
    """Which relations the model uses; ``coords`` is where it integrates."""

    links: Links = Links.DERIVED
    plate: Plate = Plate.DERIVED
    fans: FanLayout | None = None

    @property
    def coords(self) -> Coords:
        """Tilt coordinates for the derived model, polar for any printed relation."""
        if self.links is Links.DERIVED and self.plate is Plate.DERIVED:
            return Coords.TILT
        return Coords.POLAR

    @property
    def tag(self) -> str:
        """Short name used for compiled libraries."""
        base = f"{self.links.value}_{self.plate.value}"
        return base if self.fans is None else f"{base}_{self.fans.tag}"

    @property
    def n_x(self) -> int:
        """States: 7, plus the fan speeds of a lagged fan layout."""
        return N_X + (0 if self.fans is None else self.fans.n_states)

    @property
    def n_u(self) -> int:
        """Inputs: 3 heater powers, plus the fan duties."""
        return N_U + (0 if self.fans is None else self.fans.count)


@dataclass(frozen=True)
class _Symbolic:
    expr: WristExpressions
    pvec: ca.SX


@cache
def symbolic(variant: Variant, coords: Coords | None = None) -> _Symbolic:
    """The symbolic model of a variant with all constants symbolic (cached)."""
    k, pvec = symbolic_constants(variant.fans)
    e = build(k, coords or variant.coords, variant.links, variant.plate, variant.fans)
    return _Symbolic(e, pvec)


@cache
def _rk4_symbolic(variant: Variant) -> ca.Function:
    """One classic RK4 step ``(x, u, p, h) -> x+`` of a variant, uncompiled (SX)."""
    s = symbolic(variant)
    e, p = s.expr, s.pvec
    opts = {"cse": True}
    h = ca.SX.sym("h")
    f = ca.Function("f", [e.x, e.u, p], [e.xdot], opts)
    k1 = f(e.x, e.u, p)
    k2 = f(e.x + h / 2 * k1, e.u, p)
    k3 = f(e.x + h / 2 * k2, e.u, p)
    k4 = f(e.x + h * k3, e.u, p)
    xn = e.x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(f"wrist_rk4_{variant.tag}", [e.x, e.u, p, h], [xn],
                       ["x", "u", "p", "h"], ["xf"], opts)


def _vector_flags() -> tuple[str, ...]:
    """``-mavx2`` where the running CPU is x86-64 with AVX2 (read from Linux's cpuinfo).

    With ``-ffp-contract=off`` (no fused multiply-adds) vectorised code evaluates the same
    operations, so results stay bit-identical; ~20 % faster on the period function. A
    library is named by the hash of its source and flags: a machine without AVX2 that
    shares the cache builds and loads its own.
    """
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return ()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    flags = next((ln.split(":", 1)[1].split() for ln in text.splitlines()
                  if ln.startswith("flags")), [])
    return ("-mavx2",) if "avx2" in flags else ()


@cache
def period_function(variant: Variant, substeps: int) -> ca.Function:
    """One control period of ``substeps`` RK4 steps as one compiled function (cached).

    ``(x, u, p, h) -> xf``: the state ``substeps`` steps of length ``h`` later, in the
    model's coordinates. The substeps run in a loop inside the C code: one call per period
    instead of ``substeps`` calls through CasADi's virtual machine. It evaluates the same
    operations as ``substeps`` calls of :attr:`WristModel.rk4_step` (compiled without
    flags that reorder or contract floating-point operations: on x86-64 the results are
    bit-identical), vectorised with AVX2 where the CPU has it (:func:`_vector_flags`).
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    rk4 = _rk4_symbolic(variant)
    X, U = ca.MX.sym("x", rk4.size1_in(0)), ca.MX.sym("u", rk4.size1_in(1))
    P, H = ca.MX.sym("p", rk4.size1_in(2)), ca.MX.sym("h")
    xf = (rk4 if substeps == 1 else rk4.fold(substeps))(X, U, P, H)
    name = f"wrist_period_{variant.tag}_rk4x{substeps}"
    fn = ca.Function(name, [X, U, P, H], [xf], ["x", "u", "p", "h"], ["xf"])
    lib, base = f"tcawrist_{variant.tag}_period{substeps}", ("-O2", "-ffp-contract=off")
    vec = _vector_flags()
    out = compile_functions(lib, [fn], flags=base + vec)[name]
    if vec and compiler_available() and out.class_name() != "External":
        out = compile_functions(lib, [fn], flags=base)[name]  # the compiler refused -mavx2
    return out


@cache
def _functions(variant: Variant) -> dict[str, ca.Function]:
    s = symbolic(variant)
    e, p = s.expr, s.pvec
    opts = {"cse": True}
    t, z = ca.SX.sym("t"), ca.SX(0, 1)
    outs = [e.xdot] + [z] * (len(ca.dyn_out()) - 1)  # (ode, alg, quad[, zero]) by version
    dae = ca.Function(f"wrist_dae_{variant.tag}", [t, e.x, ca.SX.sym("z", 0), p, e.u],
                      outs, ca.dyn_in(), ca.dyn_out(), opts)
    rk4 = _rk4_symbolic(variant)
    ode = ca.Function(f"wrist_ode_{variant.tag}", [e.x, e.u, p], [e.xdot],
                      ["x", "u", "p"], ["xdot"], opts)
    aux = ca.Function(f"wrist_aux_{variant.tag}", [e.x, p],
                      [e.mass, e.kinetic, e.gravity, e.spring, e.lengths, e.tension],
                      ["x", "p"], ["M", "kinetic", "gravity", "spring", "L", "F"], opts)
    return compile_functions(f"tcawrist_{variant.tag}",
                             [dae, dae.jacobian(), rk4, ode, aux], flags=("-O1",))


def polar_to_tilt_state(x: Any) -> np.ndarray:
    """Convert polar states ``(..., 7)`` to tilt states ``[tx, ty, dtx, dty, T]``."""
    x = np.asarray(x, dtype=float)
    th, ph, dth, dph = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    s, c = np.sin(th / 2), np.cos(th / 2)
    cp, sp = np.cos(ph), np.sin(ph)
    out = x.copy()
    out[..., 0], out[..., 1] = s * cp, s * sp
    out[..., 2] = 0.5 * c * dth * cp - s * sp * dph
    out[..., 3] = 0.5 * c * dth * sp + s * cp * dph
    return out


def tilt_to_polar_state(xt: Any) -> np.ndarray:
    """Convert tilt states to polar ones; at ``theta = 0``: ``phi = 0``, ``dphi = 0``."""
    xt = np.asarray(xt, dtype=float)
    tx, ty, dtx, dty = xt[..., 0], xt[..., 1], xt[..., 2], xt[..., 3]
    th, ph = kin.pose_from_tilt(tx, ty)
    s, c = np.sin(th / 2), np.cos(th / 2)
    cp, sp = np.cos(ph), np.sin(ph)
    radial, tangential = dtx * cp + dty * sp, -dtx * sp + dty * cp
    out = xt.copy()
    out[..., 0], out[..., 1] = th, ph
    bent = np.hypot(tx, ty) > kin.STRAIGHT_TILT
    out[..., 2] = np.where(bent, 2 * radial / c, 2 * np.hypot(dtx, dty))
    out[..., 3] = np.where(bent, tangential / np.where(bent, s, 1.0), 0.0)
    return out


class WristModel:
    """The Lagrangian model of one TCA wrist module for a parameter set.

    Parameters
    ----------
    params
        The parameter set (see :func:`tcawrist.params.load`).
    links
        ``"derived"`` (default) or ``"paper"``: the printed joint-angle relations.
    plate
        ``"derived"`` (default) or ``"paper"``: the printed end-plate kinetic energy T0.
    """

    def __init__(self, params: WristParams, links: Links | str = Links.DERIVED,
                 plate: Plate | str = Plate.DERIVED) -> None:
        self.params = params
        self.variant = Variant(Links(links), Plate(plate), FanLayout.of(params))
        #: the model constants (the Lagrangian's; what statics and identification use)
        self.p = np.asarray(param_vector(params), dtype=float)
        #: the input ``p`` of this model's compiled dynamics: ``p``, then the fan constants
        self.p_full = (self.p if self.variant.fans is None else np.concatenate(
            [self.p, np.asarray(fan_param_vector(params), float)]))
        self._fn = _functions(self.variant)

    # ------------------------------------------------------------------ sizes
    @property
    def n_x(self) -> int:
        """Length of the state: 7, plus the fan speeds where the fans lag their duties."""
        return self.variant.n_x

    @property
    def n_u(self) -> int:
        """Length of the input: 3 heater powers, plus the fan duties."""
        return self.variant.n_u

    @property
    def n_fans(self) -> int:
        """Fan commands (0 without a ``[fan]`` section)."""
        return 0 if self.variant.fans is None else self.variant.fans.count

    def full_state(self, x: Any) -> np.ndarray:
        """A state of length :attr:`n_x`: ``x`` as it is, or a 7-entry wrist state with the
        fans at rest (speed 0)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] == self.n_x:
            return x
        if x.shape[-1] == N_X:
            pad = np.zeros(x.shape[:-1] + (self.n_x - N_X,))
            return np.concatenate([x, pad], axis=-1)
        raise ValueError(f"state must have {N_X} or {self.n_x} entries, got shape {x.shape}")

    def full_input(self, u: Any) -> np.ndarray:
        """An input of length :attr:`n_u`: ``u`` as it is, or 3 powers with the fans off."""
        u = np.asarray(u, dtype=float)
        if u.shape[-1] == self.n_u:
            return u
        if u.shape[-1] == N_U:
            pad = np.zeros(u.shape[:-1] + (self.n_u - N_U,))
            return np.concatenate([u, pad], axis=-1)
        raise ValueError(f"input must have {N_U} or {self.n_u} entries, got shape {u.shape}")

    def __repr__(self) -> str:
        return (f"WristModel({self.params.name!r}, links={self.variant.links.value!r}, "
                f"plate={self.variant.plate.value!r})")

    # ------------------------------------------------------------------ coordinates
    @property
    def coords(self) -> Coords:
        """Coordinates the model integrates in."""
        return self.variant.coords

    def to_internal(self, x: Any) -> np.ndarray:
        """Public polar state(s) -> state(s) in the integration coordinates."""
        return polar_to_tilt_state(x) if self.coords is Coords.TILT else np.array(x, float)

    def to_polar(self, xi: Any) -> np.ndarray:
        """State(s) in the integration coordinates -> public polar state(s)."""
        if self.coords is Coords.TILT:
            return tilt_to_polar_state(xi)
        xi = np.array(xi, dtype=float)
        xi[..., 1] = np.mod(xi[..., 1], 2 * np.pi)
        return xi

    def rest_state(self, theta: float = 0.0, phi: float = 0.0) -> np.ndarray:
        """Polar state at rest at a pose, TCAs at ambient temperature (fans stopped)."""
        T = self.params.environment.ambient_C
        return self.full_state(np.array([theta, phi, 0.0, 0.0, T, T, T]))

    # ------------------------------------------------------------------ kinematics
    def lengths(self, theta: Any, phi: Any) -> np.ndarray:
        """TCA lengths (m) at a pose (inverse kinematics, Eqs. 4-6); last axis = TCA."""
        g = self.params.geometry
        return kin.lengths(g.plate_distance_m, g.plate_radius_m, np.asarray(theta, float),
                           np.asarray(phi, float))

    def pose(self, lengths: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` from TCA lengths (forward kinematics)."""
        g = self.params.geometry
        return kin.pose(g.plate_distance_m, g.plate_radius_m, lengths)

    def jacobian(self, theta: Any, phi: Any) -> np.ndarray:
        """``dL/d(theta, phi)`` (m/rad), shape (..., 3, 2)."""
        return kin.length_jacobian(self.params.geometry.plate_radius_m, theta, phi)

    # ------------------------------------------------------------------ dynamics
    def dynamics_internal(self, xi: Any, u: Any) -> np.ndarray:
        """``dx/dt`` in the integration coordinates."""
        return np.asarray(self._fn[f"wrist_ode_{self.variant.tag}"](
            self.full_state(xi), self.full_input(u), self.p_full)).ravel()

    def dynamics(self, x: Any, u: Any) -> np.ndarray:
        """``dx/dt`` of the public polar state ``x`` under powers ``u`` (W).

        For the derived model this is computed in tilt coordinates and converted; at
        ``theta = 0`` the direction's acceleration is undefined and returned as 0.
        """
        x = self.full_state(x)
        if self.coords is Coords.POLAR:
            return self.dynamics_internal(x, u)
        xt = polar_to_tilt_state(x)
        d = self.dynamics_internal(xt, u)
        th, ph, dth, dph = x[:4]
        s, c = np.sin(th / 2), np.cos(th / 2)
        cp, sp = np.cos(ph), np.sin(ph)
        acc_r, acc_t = d[2] * cp + d[3] * sp, -d[2] * sp + d[3] * cp
        ddth = 2 * (acc_r + s * dph**2 + 0.25 * s * dth**2) / c
        ddph = (acc_t - c * dth * dph) / s if s > 0 else 0.0
        return np.concatenate([[dth, dph, ddth, ddph], d[4:]])

    def _aux(self, xi: np.ndarray) -> list[np.ndarray]:
        return [np.asarray(v) for v in self._fn[f"wrist_aux_{self.variant.tag}"](
            self.full_state(xi), self.p_full)]

    def mass_matrix(self, theta: float, phi: float) -> np.ndarray:
        """Inertia matrix M(theta, phi) in polar coordinates (SI, 2x2)."""
        if self.coords is Coords.POLAR:
            return self._aux(self.rest_state(theta, phi))[0]
        Mt = self.mass_matrix_tilt(*kin.tilt_from_pose(theta, phi))
        s, c = np.sin(theta / 2), np.cos(theta / 2)
        J = np.array([[0.5 * c * np.cos(phi), -s * np.sin(phi)],
                      [0.5 * c * np.sin(phi), s * np.cos(phi)]])
        return J.T @ Mt @ J

    def mass_matrix_tilt(self, tx: float, ty: float) -> np.ndarray:
        """Inertia matrix in the tilt coordinates (derived model only)."""
        if self.coords is not Coords.TILT:
            raise ValueError("the printed model has no tilt-coordinate form")
        T = self.params.environment.ambient_C
        return self._aux(np.array([tx, ty, 0, 0, T, T, T]))[0]

    def energy(self, x: Any) -> float:
        """Kinetic + gravitational + TCA elastic energy (J) of a polar state.

        The elastic energy is ``sum 1/2 k (L - L0 + c (T - T_amb)/k)^2``: with the
        temperatures held constant, the TCA force of Eq. (2) derives from it.
        """
        _, kinetic, grav, spring, _, _ = self._aux(self.to_internal(x))
        return float((kinetic + grav + spring).item())

    def tensions(self, x: Any) -> np.ndarray:
        """TCA tensions (N) of a polar state, Eq. (2)."""
        return self._aux(self.to_internal(x))[5].ravel()

    # ------------------------------------------------------------------ compiled pieces
    @property
    def dae(self) -> ca.Function:
        """Compiled DAE function (CasADi integrator scheme, constants as ``p``)."""
        return self._fn[f"wrist_dae_{self.variant.tag}"]

    @property
    def rk4_step(self) -> ca.Function:
        """Compiled single RK4 step ``(x, u, p, h) -> x+`` in the integration coordinates."""
        return self._fn[f"wrist_rk4_{self.variant.tag}"]

    def rk4_period(self, substeps: int) -> ca.Function:
        """Compiled control period of ``substeps`` RK4 steps (:func:`period_function`)."""
        return period_function(self.variant, int(substeps))
