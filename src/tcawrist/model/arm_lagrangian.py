"""The arm's Lagrangian as CasADi expressions: N wrist modules in series.

The generalized coordinates are each module's own tilt coordinates, stacked base to tip,
``q = [tx_1, ty_1, ..., tx_N, ty_N]``: module *i*'s end plate has, relative to its base
frame, exactly the pose of the single wrist (``p = h (tx, ty, cos theta/2)``, quaternion
``(cos theta/2, -ty, tx, 0)``), and module *i*'s base frame is module *i-1*'s end-plate frame.

One Lagrangian for the whole chain: every rigid body of every module (end plate, three long
links, the module payload, the mounted mass, the TCAs' lumped masses, the next module's base
plate, the tip payload) contributes ``1/2 m |v|^2 + 1/2 w^T I w`` with its world velocity
``v = (d p / d q) dq`` and its body rate composed through the chain,
``Omega_i = Omega_{i-1} + R_{i-1} omega_i``. The bodies are the wrist's
(:mod:`tcawrist.model.lagrangian`) placed in their module's base frame. The mass matrix,
Coriolis and gravity terms come from automatic differentiation, as for the wrist. The TCA
forces are internal to a module: their virtual work depends only on that module's lengths,
so each module's TCA and friction terms are the wrist's, in its own coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import casadi as ca

from tcawrist.arm_params import ArmParams
from tcawrist.model.kinematics import TCA_ANGLES_RAD
from tcawrist.model.lagrangian import (
    CONSTANTS,
    LEG_ANGLES_RAD,
    N_CONSTANTS,
    _rot_from_quat,
    constants,
)

__all__ = [
    "ARM_GLOBALS",
    "MODULE_EXTRAS",
    "ArmExpressions",
    "Formulation",
    "LinkModel",
    "arm_constants",
    "arm_param_vector",
    "build_arm",
    "n_arm_constants",
    "symbolic_arm_constants",
]


class LinkModel(StrEnum):
    """How the three long links of each module enter the kinetic energy."""

    ROD = "rod"  #: rigid rod pivoting at its base with its inertia (the wrist's model)
    LUMPED = "lumped"  #: half the link mass at its base pivot, half on the end-plate rim


class Formulation(StrEnum):
    """How the equations of motion are derived from the bodies (same equations)."""

    PROJECTED = "projected"  #: projected Newton-Euler (Kane) with AD body Jacobians
    LAGRANGE = "lagrange"  #: Euler-Lagrange on the kinetic energy, by AD (as the wrist)


#: Per-module constants beyond the wrist's (order of :func:`arm_param_vector`).
MODULE_EXTRAS: tuple[tuple[str, int], ...] = (
    ("base_mass", 1), ("mounted_mass", 1), ("tca_mass_side", 1))
#: Arm-wide constants: tip payload, its offset, gravity vector in the base frame.
ARM_GLOBALS: tuple[tuple[str, int], ...] = (("tip_payload", 1), ("tip_offset", 1), ("gvec", 3))
_N_EXTRA = sum(n for _, n in MODULE_EXTRAS)
_N_GLOBAL = sum(n for _, n in ARM_GLOBALS)


def n_arm_constants(n_modules: int) -> int:
    """Length of the constant vector of an N-module arm."""
    return n_modules * (N_CONSTANTS + _N_EXTRA) + _N_GLOBAL


def arm_constants(a: ArmParams) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Numeric constants (SI): one wrist dictionary per module (with the extras), globals."""
    ks = []
    for m in a.modules:
        k = constants(m.wrist)
        k.update(base_mass=m.base_mass_kg, mounted_mass=m.mounted_mass_kg,
                 tca_mass_side=m.count_per_side * m.tca_mass_kg)
        ks.append(k)
    glob = {"tip_payload": a.payload_kg, "tip_offset": a.payload_offset_m,
            "gvec": a.gravity_vector}
    return ks, glob


def arm_param_vector(a: ArmParams) -> list[float]:
    """All constants as one flat vector: modules' wrist constants, extras, globals."""
    ks, glob = arm_constants(a)
    out: list[float] = []

    def put(d: dict[str, Any], spec: tuple[tuple[str, int], ...]) -> None:
        for name, n in spec:
            out.extend(d[name] if n > 1 else [d[name]])

    for k in ks:
        put(k, CONSTANTS)
    for k in ks:
        put(k, MODULE_EXTRAS)
    put(glob, ARM_GLOBALS)
    return [float(v) for v in out]


def symbolic_arm_constants(n_modules: int) -> tuple[list[dict[str, Any]], dict[str, Any],
                                                     ca.SX]:
    """Constants as entries of one symbolic vector (layout of :func:`arm_param_vector`)."""
    pvec = ca.SX.sym("p", n_arm_constants(n_modules))
    i = 0

    def take(spec: tuple[tuple[str, int], ...]) -> dict[str, Any]:
        nonlocal i
        d: dict[str, Any] = {}
        for name, n in spec:
            d[name] = tuple(pvec[i + j] for j in range(n)) if n > 1 else pvec[i]
            i += n
        return d

    ks = [take(CONSTANTS) for _ in range(n_modules)]
    for k in ks:
        k.update(take(MODULE_EXTRAS))
    glob = take(ARM_GLOBALS)
    return ks, glob, pvec


# --------------------------------------------------------------------------- kinematics
def _rz(a: float) -> ca.DM:
    c, s = math.cos(a), math.sin(a)
    return ca.DM([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _local(h: Any, tx: Any, ty: Any) -> tuple[Any, Any, Any]:
    """Module-local end-plate pose: ``cos(theta/2)``, position, rotation."""
    w = ca.sqrt(1 - tx * tx - ty * ty)
    return w, h * ca.vertcat(tx, ty, w), _rot_from_quat(w, -ty, tx, 0)


@dataclass(frozen=True)
class ArmExpressions:
    """Symbols and expressions of the arm model (N modules).

    Attributes
    ----------
    n
        Number of modules.
    q, dq, T, u : SX
        Tilt coordinates (2N), rates (2N), TCA temperatures (3N, °C), powers (3N, W);
        module-major (module 1's three TCAs first).
    x, xdot : SX
        State ``[q, dq, T]`` (7N) and its rate.
    mass : SX
        Mass matrix (2N x 2N).
    kinetic, gravity, spring : SX
        Kinetic energy, gravitational potential, TCA elastic energy (J).
    lengths, tension : SX
        TCA lengths (m) and tensions (N), 3N each.
    static_force : SX
        ``-d(gravity + spring)/dq`` (2N): zero at a static equilibrium at temperatures T.
    R, p : list of SX
        End-plate rotations and centres in the arm's base frame.
    tip : SX
        Centre of the last end plate.
    """

    n: int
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
    qddot: ca.SX
    static_force: ca.SX
    R: list[ca.SX]
    p: list[ca.SX]
    tip: ca.SX


class _Bodies:
    """Collects the chain's rigid bodies (world position, body rate, inertia) and point masses."""

    def __init__(self) -> None:
        self.items: list[tuple[Any, ca.SX, Any, tuple[Any, Any, Any] | None]] = []

    def point(self, mass: Any, pos: ca.SX) -> None:
        self.items.append((mass, pos, None, None))

    def body(self, mass: Any, pos: ca.SX, om_body: ca.SX, inertia: tuple[Any, Any, Any]
             ) -> None:
        self.items.append((mass, pos, om_body, inertia))

    def energies(self, q: ca.SX, dq: ca.SX, gvec: ca.SX) -> tuple[Any, Any]:
        """Kinetic energy and gravitational potential of all bodies."""
        kin: Any = 0
        grav: Any = 0
        for mass, pos, om, inertia in self.items:
            v = ca.jacobian(pos, q) @ dq
            kin += 0.5 * mass * ca.dot(v, v)
            grav -= mass * ca.dot(gvec, pos)
            if om is not None:
                kin += 0.5 * (inertia[0] * om[0] ** 2 + inertia[1] * om[1] ** 2
                              + inertia[2] * om[2] ** 2)
        return kin, grav

    def projected(self, q: ca.SX, dq: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Mass matrix and velocity-dependent force by projected Newton-Euler (Kane).

        ``M = sum J_v^T m J_v + J_w^T I J_w`` and
        ``b = sum J_v^T m (dJ_v dq) + J_w^T (I (dJ_w dq) + w x I w)`` with the body
        Jacobians from AD; the Euler-Lagrange equations are ``M qdd + b = Q - dV/dq``.
        """
        n = q.numel()
        M: Any = ca.SX.zeros(n, n)
        b: Any = ca.SX.zeros(n, 1)
        for mass, pos, om, inertia in self.items:
            J = ca.jacobian(pos, q)
            a = ca.jtimes(J @ dq, q, dq)  # acceleration at qdd = 0
            M += mass * (J.T @ J)
            b += J.T @ (mass * a)
            if om is not None:
                Jw = ca.jacobian(om, dq)  # the body rate is linear in dq
                I = ca.diag(ca.vertcat(*inertia))
                dw = ca.jtimes(om, q, dq)
                M += Jw.T @ I @ Jw
                b += Jw.T @ (I @ dw + ca.cross(om, I @ om))
        return M, b


def build_arm(ks: list[dict[str, Any]], glob: dict[str, Any],
              links: LinkModel | str = LinkModel.ROD,
              formulation: Formulation | str = Formulation.PROJECTED) -> ArmExpressions:
    """Build the symbolic model of an N-module arm.

    Parameters
    ----------
    ks
        Per-module constants (:func:`arm_constants` or :func:`symbolic_arm_constants`).
    glob
        Arm-wide constants (tip payload, its offset, gravity vector).
    links
        ``"rod"`` (default): each long link a rigid rod with its inertia, as in the wrist;
        ``"lumped"``: half its mass at its base pivot, half at the end-plate rim point it
        reaches (the simplification whose error docs/arm.md quantifies).
    formulation
        ``"projected"`` (default): mass matrix and velocity terms by projected Newton-Euler
        from the bodies' AD Jacobians; ``"lagrange"``: by differentiating the kinetic
        energy (Hessian in dq, Euler-Lagrange), as the wrist. Both give the same equations
        (test); the projected one is several times smaller (docs/arm.md).
    """
    links, formulation = LinkModel(links), Formulation(formulation)
    n = len(ks)
    q, dq = ca.SX.sym("q", 2 * n), ca.SX.sym("dq", 2 * n)
    T, u = ca.SX.sym("T", 3 * n), ca.SX.sym("u", 3 * n)
    gvec = ca.vertcat(*glob["gvec"])
    E = _Bodies()
    Rb: Any = ca.SX.eye(3)
    pb: Any = ca.SX.zeros(3, 1)
    Om: Any = ca.SX.zeros(3, 1)  # world angular velocity of the current base frame
    Rs, ps, Ls, Fs = [], [], [], []
    Q: Any = ca.SX.zeros(2 * n, 1)
    spring: Any = 0
    Tdots = []
    anchors = [ca.DM([math.cos(a), math.sin(a), 0.0]) for a in TCA_ANGLES_RAD]
    for i, k in enumerate(ks):
        qi, dqi = q[2 * i:2 * i + 2], dq[2 * i:2 * i + 2]
        tx, ty = qi[0], qi[1]
        h, r, l2, d0 = k["h"], k["r"], k["l2"], k["delta0"]
        I_perp, I_axis, I_perp2 = k["I_link"][0], k["I_link"][1], k["I_link"][2]

        # ---------------------------------------------- parts riding on the base frame
        if i > 0:  # module 1's base is the mount
            mb = k["base_mass"]
            E.body(mb, pb, Rb.T @ Om, (mb * r * r / 4, mb * r * r / 4, mb * r * r / 2))
            for e in anchors:
                E.point(k["tca_mass_side"] / 2, pb + Rb @ (r * e))

        # ---------------------------------------------- end plate (the wrist's body)
        w, pos, R = _local(h, tx, ty)
        qv = ca.vertcat(-ty, tx, 0)
        dqv = ca.jacobian(qv, qi) @ dqi
        dw = ca.jacobian(w, qi) @ dqi
        om_loc = 2 * (w * dqv - dw * qv + ca.cross(qv, dqv))  # spatial, in the base frame
        Om_e = Om + Rb @ om_loc
        R_e, p_e = Rb @ R, pb + Rb @ pos
        M = k["M"]
        E.body(M, p_e, R_e.T @ Om_e, (M * r * r / 4, M * r * r / 4, M * r * r / 2))
        E.point(k["payload"], p_e + k["payload_offset"] * R_e[:, 2])
        E.point(k["mounted_mass"], p_e)
        for e in anchors:
            E.point(k["tca_mass_side"] / 2, p_e + R_e @ (r * e))

        # ---------------------------------------------- the three long links
        for beta in LEG_ANGLES_RAD:
            gam = beta - math.pi / 2  # leg frame: y axis points radially to the leg
            Rg = _rz(gam)
            pivot = r * ca.vertcat(math.cos(beta), math.sin(beta), 0)
            if links is LinkModel.ROD:
                ax = tx * math.cos(gam) + ty * math.sin(gam)
                ay = -tx * math.sin(gam) + ty * math.cos(gam)
                d1c, d2c = ca.atan2(ax, w), ca.asin(-ay)
                alpha = d2c + d0
                ca_, sa = ca.cos(alpha), ca.sin(alpha)
                axis = ca.vertcat(ca.sin(d1c) * ca_, -sa, ca.cos(d1c) * ca_)
                com = pb + Rb @ (pivot + Rg @ (0.5 * l2 * axis))
                dd1 = ca.jacobian(d1c, qi) @ dqi
                dal = ca.jacobian(alpha, qi) @ dqi
                c1, s1 = ca.cos(d1c), ca.sin(d1c)
                Ryx = ca.vertcat(ca.horzcat(c1, s1 * sa, s1 * ca_),
                                 ca.horzcat(0, ca_, -sa),
                                 ca.horzcat(-s1, c1 * sa, c1 * ca_))  # R_y(d1) R_x(alpha)
                wl = ca.vertcat(dal, dd1 * ca_, -dd1 * sa)  # relative body rate (wrist)
                om_body = (Rb @ Rg @ Ryx).T @ Om + wl
                E.body(k["m"], com, om_body, (I_perp, I_perp2, I_axis))
            else:
                # top of the rod at rest: 2r across the plate, i.e. the rim point opposite
                E.point(k["m"] / 2, pb + Rb @ pivot)
                E.point(k["m"] / 2, p_e + R_e @ (-pivot))

        # ---------------------------------------------- TCAs (internal to the module)
        L = ca.vertcat(*[h - 2 * r * (tx * math.cos(a) + ty * math.sin(a))
                         for a in TCA_ANGLES_RAD])
        JL = ca.jacobian(L, qi)
        Ldot = JL @ dqi
        kk, bb, cc = (ca.vertcat(*k[nm]) for nm in ("k", "b", "c"))
        Ti = T[3 * i:3 * i + 3]
        dT = Ti - k["T_amb"]
        tension = kk * (L - k["L0"]) + bb * Ldot + cc * dT  # Eq. (2)
        spring += 0.5 * ca.sum1(kk * (L - k["L0"] + cc * dT / kk) ** 2)
        Qi = -JL.T @ tension
        rate = 2 * dqi  # d(tilt)/dt ~ relative plate angular velocity (rad/s), as the wrist
        Qi += -2 * k["friction"] * rate / ca.sqrt(ca.dot(rate, rate) + k["v_fric"] ** 2)
        Q[2 * i:2 * i + 2] = Qi
        lam = ca.vertcat(*k["lam"]) * (1 + k["kappa"] * dT)
        Tdots.append((u[3 * i:3 * i + 3] - lam * dT) / ca.vertcat(*k["C_th"]))  # Eq. (1)
        Ls.append(L)
        Fs.append(tension)

        Rb, pb, Om = R_e, p_e, Om_e
        Rs.append(R_e)
        ps.append(p_e)

    E.point(glob["tip_payload"], pb + glob["tip_offset"] * Rb[:, 2])

    kin, grav = E.energies(q, dq, gvec)
    if formulation is Formulation.LAGRANGE:
        Mq = ca.hessian(kin, dq)[0]
        pmom = ca.gradient(kin, dq)
        rhs = Q + ca.gradient(kin, q) - ca.jacobian(pmom, q) @ dq - ca.gradient(grav, q)
    else:
        Mq, bias = E.projected(q, dq)
        rhs = Q - bias - ca.gradient(grav, q)
    qdd = ca.solve(Mq, rhs)
    x = ca.vertcat(q, dq, T)
    xdot = ca.vertcat(dq, qdd, *Tdots)
    static = -ca.gradient(grav + spring, q)
    return ArmExpressions(n=n, q=q, dq=dq, T=T, u=u, x=x, xdot=xdot, mass=Mq, kinetic=kin,
                          gravity=grav, spring=spring, lengths=ca.vertcat(*Ls),
                          tension=ca.vertcat(*Fs), qddot=qdd, static_force=static, R=Rs, p=ps,
                          tip=pb)
