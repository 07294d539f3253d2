"""The wrist's Lagrangian dynamics as CasADi expressions: the one source of model truth.

Everything here is symbolic (CasADi ``SX``): kinetic and potential energy are written from
the geometry (plate pose from ``^oT_e``, Eq. 3; leg joint angles from the leg chain,
Eq. 'forward-trans'), and the mass matrix, Coriolis and gravity terms are obtained by
automatic differentiation of the Lagrangian. Simulation, NMPC and identification all
compile their functions from :func:`build`. The derivation is in docs/model.md.

Generalized coordinates are either the tilt coordinates ``(tx, ty)`` (default, regular at
``theta = 0``) or the paper's polar ``(theta, phi)``. Model constants may be numbers or
CasADi symbols (identification makes some of them symbolic).

A parameter set with a ``[fan]`` section adds fan duties as inputs (after the three heater
powers) and, with a spin-up lag, the fan speeds as states (after the temperatures): forced
convection multiplies each conductance by ``1 + g_i`` (:mod:`tcawrist.model.fan`,
docs/fans.md). Without fans the expressions are the ones of the model without them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import casadi as ca

from tcawrist.model.fan import mixing_matrix, shape
from tcawrist.model.kinematics import TCA_ANGLES_RAD
from tcawrist.params import WristParams

__all__ = [
    "Coords", "Links", "Plate", "WristExpressions", "CONSTANTS", "constants", "param_vector",
    "symbolic_constants", "build", "FanLayout", "fan_constants", "fan_param_vector",
]


class Coords(StrEnum):
    """Generalized coordinates of the Lagrangian."""

    TILT = "tilt"
    POLAR = "polar"


class Links(StrEnum):
    """Joint-angle relations of the three supporting legs."""

    DERIVED = "derived"  #: decomposition of the plate rotation onto the leg's joint axes
    PAPER = "paper"  #: Eqs. (delta_1, delta_2) as printed; polar coordinates only


class Plate(StrEnum):
    """End-plate kinetic energy."""

    DERIVED = "derived"  #: from the plate pose ^oT_e (thin disc of radius r)
    PAPER = "paper"  #: T0 as printed


#: Leg j's base joint lies at the same angle as TCA j: the chain of Eq. 'forward-trans'
#: starts at (0, r, 0), i.e. at 90°.
LEG_ANGLES_RAD = TCA_ANGLES_RAD


#: Names and sizes of the model constants, in the order of :func:`param_vector`.
CONSTANTS: tuple[tuple[str, int], ...] = (
    ("h", 1), ("r", 1), ("l2", 1), ("delta0", 1), ("M", 1), ("m", 1), ("I_link", 3),
    ("payload", 1), ("payload_offset", 1), ("g", 1), ("T_amb", 1), ("L0", 1),
    ("k", 3), ("b", 3), ("c", 3), ("C_th", 3), ("lam", 3),
    ("friction", 1), ("v_fric", 1), ("kappa", 1),
)
N_CONSTANTS = sum(n for _, n in CONSTANTS)


@dataclass(frozen=True)
class FanLayout:
    """The fan inputs of a model: ``count`` duty commands (3: one per TCA; 1: shared), and
    whether the fan speeds lag the duties (then they are ``count`` more states)."""

    count: int
    lagged: bool = True

    def __post_init__(self) -> None:
        if self.count not in (1, 3):
            raise ValueError(f"FanLayout: count must be 1 or 3, got {self.count}")

    @classmethod
    def of(cls, p: WristParams) -> FanLayout | None:
        """The layout of a parameter set's ``[fan]`` section (None without one)."""
        if p.fan is None:
            return None
        return cls(p.fan.count, p.fan.spin_up_s > 0.0)

    @property
    def n_states(self) -> int:
        """Fan-speed states (``count`` with a spin-up lag, else 0)."""
        return self.count if self.lagged else 0

    @property
    def tag(self) -> str:
        """Short name used for compiled libraries."""
        return f"fan{self.count}{'lag' if self.lagged else ''}"

    def constants(self) -> tuple[tuple[str, int], ...]:
        """Names and sizes of the fan constants (order of :func:`fan_param_vector`)."""
        return (("fan_gain", 3), ("fan_exponent", 1), ("fan_rate", 1),
                ("fan_mix", 3 * self.count))


def fan_constants(p: WristParams) -> dict[str, Any]:
    """Numeric fan constants of a parameter set with a ``[fan]`` section.

    ``fan_gain``: ``g_max k_i`` per TCA; ``fan_exponent``: ``m``; ``fan_rate``:
    ``1 / spin_up_s`` (0 without a lag: the speed is the duty); ``fan_mix``: the mixing
    matrix ``W`` (3 x count) row by row.
    """
    f = p.fan
    if f is None:
        raise ValueError(f"parameter set {p.name!r} has no [fan] section")
    return {"fan_gain": tuple(f.max_gain * k for k in f.gain_scale),
            "fan_exponent": f.exponent,
            "fan_rate": 1.0 / f.spin_up_s if f.spin_up_s > 0 else 0.0,
            "fan_mix": tuple(mixing_matrix(f.placement, f.neighbour_fraction).ravel())}


def fan_param_vector(p: WristParams) -> list[float]:
    """The fan constants of a parameter set as one flat vector (empty without fans)."""
    layout = FanLayout.of(p)
    if layout is None:
        return []
    k = fan_constants(p)
    out: list[float] = []
    for name, n in layout.constants():
        out.extend(k[name] if n > 1 else [k[name]])
    return out


def param_vector(p: WristParams) -> list[float]:
    """The model constants of a parameter set as one flat vector (order of CONSTANTS)."""
    k = constants(p)
    out: list[float] = []
    for name, n in CONSTANTS:
        out.extend(k[name] if n > 1 else [k[name]])
    return out


def symbolic_constants(fans: FanLayout | None = None) -> tuple[dict[str, Any], ca.SX]:
    """Constants as entries of one symbolic vector ``pvec`` (for compiled functions); with
    ``fans``, the fan constants follow the model's (:func:`fan_param_vector`)."""
    layout = CONSTANTS + (fans.constants() if fans is not None else ())
    pvec = ca.SX.sym("p", sum(n for _, n in layout))
    k: dict[str, Any] = {}
    i = 0
    for name, n in layout:
        k[name] = tuple(pvec[i + j] for j in range(n)) if n > 1 else pvec[i]
        i += n
    return k, pvec


def constants(p: WristParams) -> dict[str, Any]:
    """Numeric model constants (SI) of a parameter set; entries may be replaced by symbols."""
    e = p.effective_tca()
    return {
        "h": p.geometry.plate_distance_m,
        "r": p.geometry.plate_radius_m,
        "l2": p.geometry.long_link_length_m,
        "delta0": p.link_rest_angle_rad,
        "M": p.mass.plate_mass_kg,
        "m": p.mass.link_mass_kg,
        "I_link": p.mass.link_inertia_kg_m2,
        "payload": p.mass.payload_kg,
        "payload_offset": p.mass.payload_offset_m,
        "g": p.environment.gravity_m_per_s2,
        "T_amb": p.environment.ambient_C,
        "L0": p.tca.rest_length_m,
        "k": e["k"],
        "b": e["b"],
        "c": e["c"],
        "C_th": e["C_th"],
        "lam": e["lam"],
        "friction": p.twin.joint_friction_N_m,
        "v_fric": p.twin.friction_velocity_rad_s,
        "kappa": p.twin.convection_per_K,
    }


def _rot_from_quat(w: Any, x: Any, y: Any, z: Any) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def _velocity(X: ca.SX, q: ca.SX, dq: ca.SX) -> ca.SX:
    return ca.jacobian(X, q) @ dq


@dataclass(frozen=True)
class WristExpressions:
    """Symbols and expressions of one model variant.

    Attributes
    ----------
    q, dq, T, u : SX
        Generalized coordinates (2), their rates (2), TCA temperatures (3, °C), inputs:
        powers (3, W), then the fan duties (``fans.count``, in [0, 1]) where there are fans.
    x : SX
        State ``[q, dq, T]`` (7), then the fan speeds (``fans.n_states``).
    xdot : SX
        ``dx/dt``.
    mass : SX
        Mass matrix M(q) (2x2).
    kinetic, gravity, spring : SX
        Kinetic energy, gravitational potential, TCA elastic energy (J).
    lengths, tension : SX
        TCA lengths (m) and tensions (N).
    tilt : SX
        Tilt coordinates (tx, ty) as functions of q.
    fans : FanLayout or None
        The fan inputs (None: no fans).
    multiplier : SX
        Conductance multiplier ``1 + g_i`` of forced convection (3; 1 without fans).
    """

    coords: Coords
    q: ca.SX
    dq: ca.SX
    T: ca.SX
    u: ca.SX
    x: ca.SX
    xdot: ca.SX
    mass: ca.SX
    kinetic: ca.SX
    gravity: ca.SX
    spring: ca.SX
    lengths: ca.SX
    tension: ca.SX
    tilt: ca.SX
    qddot: ca.SX
    fans: FanLayout | None = None
    multiplier: ca.SX | None = None


def build(
    k: dict[str, Any],
    coords: Coords | str = Coords.TILT,
    links: Links | str = Links.DERIVED,
    plate: Plate | str = Plate.DERIVED,
    fans: FanLayout | None = None,
) -> WristExpressions:
    """Build the symbolic wrist model.

    Parameters
    ----------
    k
        Model constants, from :func:`constants` (values may be CasADi symbols).
    coords
        Generalized coordinates: ``"tilt"`` (regular everywhere) or ``"polar"`` (theta, phi).
    links
        ``"derived"`` joint angles from the leg chain, or the printed ``"paper"`` relations
        (polar coordinates only: they are not defined as functions of the tilt).
    plate
        ``"derived"`` end-plate kinetic energy from ^oT_e, or the printed ``"paper"`` T0
        (polar coordinates only).
    fans
        Fan inputs (:class:`FanLayout`; ``k`` then holds the fan constants of
        :func:`fan_constants`), or None for none.
    """
    coords, links, plate = Coords(coords), Links(links), Plate(plate)
    if coords is Coords.TILT and (links is Links.PAPER or plate is Plate.PAPER):
        raise ValueError("the printed ('paper') relations need coords='polar'")
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    n_fan = 0 if fans is None else fans.count
    T, u = ca.SX.sym("T", 3), ca.SX.sym("u", 3 + n_fan)
    h, r, l2, d0 = k["h"], k["r"], k["l2"], k["delta0"]
    M, m, g = k["M"], k["m"], k["g"]
    I_perp, I_axis = k["I_link"][0], k["I_link"][1]
    I_perp2 = k["I_link"][2]

    if coords is Coords.TILT:
        tx, ty = q[0], q[1]
    else:
        tx, ty = ca.sin(q[0] / 2) * ca.cos(q[1]), ca.sin(q[0] / 2) * ca.sin(q[1])
    w = ca.sqrt(1 - tx * tx - ty * ty)  # cos(theta/2)
    tilt = ca.vertcat(tx, ty)

    # ----------------------------------------------------------------- end plate
    pos = h * ca.vertcat(tx, ty, w)  # p_e of ^oT_e: h (sin(th/2) cos ph, .., cos(th/2))
    R = _rot_from_quat(w, -ty, tx, 0)  # R_z(phi) R_y(theta) R_z(-phi)
    if plate is Plate.DERIVED:
        v = _velocity(pos, q, dq)
        # spatial rate of the unit quaternion (w, qv): omega = 2 (w dqv - dw qv + qv x dqv)
        qv = ca.vertcat(-ty, tx, 0)
        dqv, dw = _velocity(qv, q, dq), _velocity(w, q, dq)
        om = R.T @ (2 * (w * dqv - dw * qv + ca.cross(qv, dqv)))
        I_d, I_a = M * r * r / 4, M * r * r / 2  # thin disc
        kin = 0.5 * M * ca.dot(v, v) + 0.5 * (I_d * (om[0] ** 2 + om[1] ** 2) + I_a * om[2] ** 2)
    else:
        th = q[0]
        kin = M / 8 * ((h * h + r * r) * dq[0] ** 2
                       + (r * r * (1 + ca.cos(th) ** 2) + 4 * h * h * ca.sin(th / 2) ** 2)
                       * dq[1] ** 2)
    grav = M * g * pos[2]
    # payload: point mass on the plate axis, payload_offset above the plate centre
    pl = pos + k["payload_offset"] * R[:, 2]
    vpl = _velocity(pl, q, dq)
    kin += 0.5 * k["payload"] * ca.dot(vpl, vpl)
    grav += k["payload"] * g * pl[2]

    # ----------------------------------------------------------------- legs
    for beta in LEG_ANGLES_RAD:
        gam = beta - math.pi / 2  # leg frame: y axis points radially to the leg
        if links is Links.DERIVED:
            ax = tx * math.cos(gam) + ty * math.sin(gam)  # tilt in the leg frame
            ay = -tx * math.sin(gam) + ty * math.cos(gam)
            # plate quaternion in the leg frame (w, -ay, ax, 0) = q_y(d1c) q_x(2 d2c) q_y(d1c)
            d1c = ca.atan2(ax, w)
            d2c = ca.asin(-ay)
            # long link orientation R_y(d1c) R_x(alpha), alpha = d2c + delta0; axis = R e_z
            alpha = d2c + d0
            com = 0.5 * l2 * ca.vertcat(ca.sin(d1c) * ca.cos(alpha), -ca.sin(alpha),
                                        ca.cos(d1c) * ca.cos(alpha))  # rod pivoting at its base
            vc = _velocity(com, q, dq)
            dd1, dal = _velocity(d1c, q, dq), _velocity(alpha, q, dq)
            # body rate of R_y(d1) R_x(alpha): R_x(alpha)^T (dd1 e_y) + dalpha e_x
            wl = ca.vertcat(dal, dd1 * ca.cos(alpha), -dd1 * ca.sin(alpha))
            kin += 0.5 * m * ca.dot(vc, vc) + 0.5 * (
                I_perp * wl[0] ** 2 + I_perp2 * wl[1] ** 2 + I_axis * wl[2] ** 2)
            grav += m * g * com[2]
        else:
            th, ph = q[0], q[1] - gam
            d1 = ca.atan(-ca.cos(ph) * ca.tan(th / 2))
            d2 = ca.atan(ca.tan(ph) * ca.sin(th))
            dd1, dd2 = _velocity(d1, q, dq), _velocity(d2, q, dq)
            om = ca.vertcat(dd1 * ca.sin(d0 - d2), -dd1 * ca.cos(d0 - d2), dd2)
            kin += m * l2 * l2 / 8 * (om[1] ** 2 + om[2] ** 2) + 0.5 * (
                I_perp * om[0] ** 2 + I_axis * om[1] ** 2 + I_perp2 * om[2] ** 2)
            grav += 0.5 * l2 * m * g * ca.cos(d0 - d2)

    # ----------------------------------------------------------------- TCAs
    L = ca.vertcat(*[h - 2 * r * (tx * math.cos(a) + ty * math.sin(a)) for a in TCA_ANGLES_RAD])
    JL = ca.jacobian(L, q)
    Ldot = JL @ dq
    kk, bb, cc = (ca.vertcat(*k[n]) for n in ("k", "b", "c"))
    dT = T - k["T_amb"]
    tension = kk * (L - k["L0"]) + bb * Ldot + cc * dT  # Eq. (2), tension positive
    spring = 0.5 * ca.sum1(kk * (L - k["L0"] + cc * dT / kk) ** 2)
    # virtual work of a tension F_i on a length change dL_i is -F_i dL_i
    Q = -JL.T @ tension
    Jt = ca.jacobian(tilt, q)
    # smooth Coulomb friction on the tilt (twin effect; zero in the nominal model)
    rate = 2 * (Jt @ dq)  # ~ plate angular velocity (rad/s)
    Qt = -2 * k["friction"] * rate / ca.sqrt(ca.dot(rate, rate) + k["v_fric"] ** 2)
    Q += Jt.T @ Qt

    # ----------------------------------------------------------------- Euler-Lagrange
    Mq = ca.hessian(kin, dq)[0]
    pmom = ca.gradient(kin, dq)
    rhs = Q + ca.gradient(kin, q) - ca.jacobian(pmom, q) @ dq - ca.gradient(grav, q)
    qdd = ca.solve(Mq, rhs)

    lam = ca.vertcat(*k["lam"]) * (1 + k["kappa"] * dT)
    x = ca.vertcat(q, dq, T)
    if fans is None:
        Tdot = (u - lam * dT) / ca.vertcat(*k["C_th"])  # Eq. (1)
        xdot = ca.vertcat(dq, qdd, Tdot)
        return WristExpressions(coords=coords, q=q, dq=dq, T=T, u=u, x=x, xdot=xdot, mass=Mq,
                                kinetic=kin, gravity=grav, spring=spring, lengths=L,
                                tension=tension, tilt=tilt, qddot=qdd,
                                multiplier=ca.SX.ones(3))
    # forced convection (model/fan.py): speeds s lag the duties v; g_i = k_i sum_j W_ij G(s_j)
    duty = ca.fmin(ca.fmax(u[3:], 0.0), 1.0)
    if fans.lagged:
        speed = ca.SX.sym("s", fans.count)
        x = ca.vertcat(x, speed)
        sdot = (duty - speed) * k["fan_rate"]
    else:
        speed, sdot = duty, ca.SX(0, 1)
    speed = ca.fmin(ca.fmax(speed, 0.0), 1.0)
    G = [shape(speed[j], k["fan_exponent"]) for j in range(fans.count)]
    mix = k["fan_mix"]
    mult = []
    for i in range(3):
        share = mix[i * fans.count] * G[0]
        for j in range(1, fans.count):
            share = share + mix[i * fans.count + j] * G[j]
        mult.append(1.0 + k["fan_gain"][i] * share)
    multiplier = ca.vertcat(*mult)
    Tdot = (u[:3] - lam * multiplier * dT) / ca.vertcat(*k["C_th"])  # Eq. (1), fans on
    xdot = ca.vertcat(dq, qdd, Tdot, sdot)
    return WristExpressions(coords=coords, q=q, dq=dq, T=T, u=u, x=x, xdot=xdot, mass=Mq,
                            kinetic=kin, gravity=grav, spring=spring, lengths=L,
                            tension=tension, tilt=tilt, qddot=qdd, fans=fans,
                            multiplier=multiplier)
