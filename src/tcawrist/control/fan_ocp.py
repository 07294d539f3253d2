"""The fan NMPC's QP data in one compiled CasADi call (docs/fans.md, sections 7 and 9).

:func:`fan_step_function` computes, for one real-time iteration of
:class:`~tcawrist.control.fan_nmpc.FanNmpcController`, what its numpy reference
(``FanNmpcController._qp`` around the two bilinear chains) computes: the output-disturbance
filter, the model's and the guard's bilinear predictions along the linearisation point with
their Jacobians in the moves, the static pose map and its Jacobian at every stage, the
weighted tracking Jacobian ``J`` and error, the gradient, the linearised guard rows ``A``
and their bounds, and the cost at the linearisation point. The Hessian ``2 J'J + H_reg``
is one BLAS product outside (as the wrist NMPC's ``nmpc_ocp.step_function``).

**Forward sensitivities.** Where the numpy chain forms the cumulative products of the decays
``L(k, l) = a_{l+1} ... a_k`` (``p x p`` per channel) and multiplies them into the moves,
this propagates the Jacobians stage by stage: per channel ``i``,

    dT_{k+1} = a_k dT_k + b_k P_k,
    K^P_{k+1} = a_k K^P_k + b_k E_k,     K^mu_{k+1} = a_k K^mu_k + c_k Gam_k,

with ``c_k = (da/dmu) dT_k + (db/dmu) P_k``, ``E_k`` row ``k`` of the move blocking and
``Gam_k`` row ``k`` of the fan lag's gain on the moves; ``dT_{k+1,i} / dw_{j,f} =
g_i W_if K^mu_{k+1,i,j}`` (``g W`` the gains times the mixing). The same numbers to rounding
(tested against the numpy chains), ``O(p N)`` per channel instead of ``O(p^2 N)``.

**One function per layout.** Every constant of a parameter set (conductances, thermal
masses, gains, mixing, the lags' rows, the grid step, the ambient, the limit, the weights,
the static map's parameters) is an input, so one library serves every parameter set of a
layout ``(p, N, n_fans)``: the per-stage work is one small function called ``p`` times
(the generated code holds it once), which keeps the C compile short (docs/fans.md,
section 9). :func:`fan_step_function` compiles it (``compiled=True``) or returns it for
CasADi's interpreter (same numbers).
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from tcawrist.model.compiled import compile_functions
from tcawrist.model.fan import LINEAR_BELOW, shape
from tcawrist.model.statics import static_symbolic

__all__ = ["fan_step_function", "FAN_STEP_INPUTS", "FAN_STEP_OUTPUTS", "GUARD_CONSTANTS",
           "guard_advance", "stage_rows"]

#: inputs of :func:`fan_step_function`, in this order
FAN_STEP_INPUTS = ("T0", "g0", "Tg_prev", "sb_prev", "u_sent", "U", "preview", "y",
                   "offset", "residual", "u_prev", "lam", "cth", "lam_g", "cth_g", "gm",
                   "gm_g", "stages", "consts", "w", "r", "guard", "mix", "p")
#: outputs of :func:`fan_step_function`, in this order
FAN_STEP_OUTPUTS = ("J", "g", "A_T", "ub", "T", "cost", "bias", "residual_next", "Tg", "sb",
                    "limit")
#: entries of the ``guard`` input of :func:`fan_step_function` (the loop guard's copy)
GUARD_CONSTANTS = ("lam", "lam", "lam", "cth", "cth", "cth", "a", "a", "a", "ambient", "h",
                   "credit", "rise", "mean_weight", "limit", "p_max", "p_max", "p_max",
                   "gain", "gain", "gain", "exponent", "has_u")


def guard_advance(Tg: ca.MX, sb: ca.MX, u: ca.MX, gc: ca.MX, mix: ca.MX
                  ) -> tuple[ca.MX, ca.MX, ca.MX]:
    """:meth:`~tcawrist.control.fan_guard.FanGuard.advance` under the applied ``u`` (finite)
    and then :meth:`~tcawrist.control.fan_guard.FanGuard.limit`, the same arithmetic:
    ``(temperatures, speed bound, heater limit)``; ``gc`` as :data:`GUARD_CONSTANTS` (with
    ``has_u = 0``: no advance)."""
    lam, cth, a_still = gc[0:3], gc[3:6], gc[6:9]
    ta, h, credit, rise, mean_w, t_lim = gc[9], gc[10], gc[11], gc[12], gc[13], gc[14]
    p_max, k, expo, has_u = gc[15:18], gc[18:21], gc[21], gc[22]
    duty = ca.fmin(ca.fmax(u[3:], 0.0), 1.0)
    up = duty > sb
    s_end = ca.if_else(up, duty + (sb - duty) * rise, duty)
    s_mean = ca.if_else(up, duty + (sb - duty) * mean_w, duty)
    G = shape(ca.fmin(ca.fmax(s_mean, 0.0), 1.0), expo, LINEAR_BELOW)
    m = 1.0 + credit * (k * ca.mtimes(mix, G))
    a = ca.exp((((-h) * m) * lam) / cth)
    T_next = ta + a * (Tg - ta) + ((1.0 - a) / (m * lam)) * u[:3]
    T1 = ca.if_else(has_u > 0, T_next, Tg)
    s1 = ca.if_else(has_u > 0, s_end, sb)
    room = (t_lim - ta) - (T1 - ta) * a_still
    cap = lam * room / (1.0 - a_still)
    return T1, s1, ca.fmin(ca.fmax(cap, 0.0), p_max)


def stage_rows(N: int) -> int:
    """Rows of the ``stages`` input of :func:`fan_step_function` with ``N`` moves:
    ``free``, ``free_g``, then the rows ``E_k`` (N), ``Gam_k`` (N) and ``Gam_g,k`` (N)."""
    return 2 + 3 * N


def _stage(N: int, nf: int) -> ca.Function:
    """One stage of both chains, the pose map and the stage's rows of ``J`` and ``A``."""
    n = (3 + nf) * N
    nx = 3 + 6 * N
    xm, xg = ca.SX.sym("xm", nx), ca.SX.sym("xg", nx)
    d = ca.SX.sym("d", stage_rows(N))
    ref = ca.SX.sym("ref", 2)
    U = ca.SX.sym("U", n)
    g0, gg0 = ca.SX.sym("g0", nf), ca.SX.sym("gg0", nf)
    lam, cth = ca.SX.sym("lam", 3), ca.SX.sym("cth", 3)
    lam_g, cth_g = ca.SX.sym("lam_g", 3), ca.SX.sym("cth_g", 3)
    gm, gm_g = ca.SX.sym("gm", 3, nf), ca.SX.sym("gm_g", 3, nf)
    c = ca.SX.sym("c", 3)  # (T_amb, h, T_limit)
    w, bias = ca.SX.sym("w", 2), ca.SX.sym("bias", 2)
    static = static_symbolic()
    par = ca.SX.sym("p", static.size1_in(1))
    ta, h, t_lim = c[0], c[1], c[2]
    free, free_g = d[0], d[1]
    e1, ge, ge_g = d[2:2 + N], d[2 + N:2 + 2 * N], d[2 + 2 * N:2 + 3 * N]
    UP = ca.reshape(U[:3 * N], 3, N)  # column j: heater move j
    UW = ca.reshape(U[3 * N:], nf, N)  # column j: fan move j
    P = ca.mtimes(UP, e1)  # the stage's heater powers (E_k one-hot: exact)

    def chain(x: ca.SX, lam: ca.SX, cth: ca.SX, gm: ca.SX, f0: ca.SX, g: ca.SX,
              gk: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        dT = x[:3]
        KP = ca.reshape(x[3:3 + 3 * N], 3, N)
        Km = ca.reshape(x[3 + 3 * N:], 3, N)
        wbar = f0 * g + ca.mtimes(UW, gk)
        r = h * lam / cth
        mu = 1 + ca.mtimes(gm, wbar)
        la = -r * mu
        a = ca.exp(la)
        lm = lam * mu
        b = -ca.expm1(la) / lm
        da = -r * a
        db = (r * a * lm - (1 - a) * lam) / (lm * lm)
        cc = da * dT + db * P
        dT1 = a * dT + b * P
        KP1 = ca.repmat(a, 1, N) * KP + ca.mtimes(b, e1.T)
        Km1 = ca.repmat(a, 1, N) * Km + ca.mtimes(cc, gk.T)
        return ca.vertcat(dT1, ca.vec(KP1), ca.vec(Km1)), KP1, Km1

    xm1, KP, Km = chain(xm, lam, cth, gm, free, g0, ge)
    xg1, KPg, Kmg = chain(xg, lam_g, cth_g, gm_g, free_g, gg0, ge_g)
    T = ta + xm1[:3]
    Tg = ta + xg1[:3]
    _, z, dz = static(T, par)
    e = w * (z + bias - ref)
    # J rows: heater column (j, i) = w_r dz[r, i] K^P[i, j]; fan column (j, f) =
    # w_r sum_i dz[r, i] gm[i, f] K^mu[i, j]
    wdz = ca.repmat(w, 1, 3) * dz  # (2, 3)
    JP = ca.horzcat(*[wdz * ca.repmat(KP[:, j].T, 2, 1) for j in range(N)])  # column 3j + i
    JW = ca.horzcat(*[ca.mtimes(wdz, gm * ca.repmat(Km[:, j], 1, nf)) for j in range(N)])
    Jk = ca.horzcat(JP, JW)  # (2, n)
    # A rows (guard temperatures): heater column (j, i) = K^P_g[i, j] on row i; fan column
    # (j, f) = gm_g[i, f] K^mu_g[i, j]
    AP = ca.horzcat(*[ca.diag(KPg[:, j]) for j in range(N)])  # (3, 3N)
    AW = ca.horzcat(*[gm_g * ca.repmat(Kmg[:, j], 1, nf) for j in range(N)])  # (3, nf N)
    base_P = ca.sum2(KPg * UP)
    at_zero = ca.sum2(Kmg * ca.mtimes(gm_g, UW))
    ub = ca.fmax(t_lim - Tg + (base_P + at_zero), at_zero + 1e-9)
    Ak = ca.horzcat(AP, AW)  # (3, n)
    return ca.Function(f"fan_stage_n{N}_f{nf}",
                       [xm, xg, d, ref, U, g0, gg0, lam, cth, lam_g, cth_g, gm, gm_g, c, w,
                        bias, par],
                       [xm1, xg1, T, e, ca.densify(Jk.T), ca.densify(Ak.T), ub],
                       {"cse": True})


@cache
def fan_step_function(p: int, N: int, nf: int, compiled: bool = True) -> ca.Function:
    """One step's QP data of the fan NMPC (``p`` stages, ``N`` moves, ``nf`` fans).

    Inputs (:data:`FAN_STEP_INPUTS`): the model's temperatures ``T0`` (3, °C) and gain
    fractions ``g0`` (nf) now; the guard copy's temperatures ``Tg_prev`` and fan speed
    bound ``sb_prev`` before the period just applied and that period's input ``u_sent``
    (3 + nf: heater W, duties; finite), advanced here (:func:`guard_advance`); the moves ``U``
    (``n = (3 + nf) N``: heater moves then fan moves, each row-major); the reference
    ``preview`` (2 x p: ``theta``, ``phi`` in rad); the measured pose ``y``; the
    estimator's top-view ``offset`` and the disturbance filter's ``residual`` (2, rad);
    ``u_prev`` (3 + nf: heater W, fan gain fractions); the model's ``lam``, ``cth`` (3,
    scaled) and the guard's ``lam_g``, ``cth_g``; the gains times the mixing ``gm`` and
    ``gm_g`` (3 x nf); ``stages`` (:func:`stage_rows` x p: column ``k`` holds ``free_k``,
    ``free_g,k``, ``E_k``, ``Gam_k``, ``Gam_g,k``); ``consts = (T_amb, h, T_limit,
    alpha)``; the weights ``w`` (2: ``sqrt(Q)`` in the angle unit) and ``r`` (4: ``R`` of
    the heaters, ``R_f``); the guard's constants ``guard`` (:data:`GUARD_CONSTANTS`) and the
    fans' mixing ``mix`` (3 x nf); the static map's parameter vector ``p``.

    Outputs (:data:`FAN_STEP_OUTPUTS`): the weighted Jacobian ``J`` (2p x n: ``H = 2 J'J +
    H_reg``), the gradient ``g`` (n), the guard rows' matrix transposed ``A_T`` (n x 3p: its
    column-major buffer is ``A`` row-major), their bounds ``ub`` (3p), the predicted
    temperatures ``T`` (3 x p), the tracking ``cost`` ``e'e``, the disturbance ``bias =
    offset + residual_next``, the filter's ``residual_next``, and the guard copy's new
    temperatures ``Tg``, speed bound ``sb`` and heater ``limit`` for the coming period.
    """
    n = (3 + nf) * N
    st = _stage(N, nf)
    static = static_symbolic()
    T0, Tg_prev = ca.MX.sym("T0", 3), ca.MX.sym("Tg_prev", 3)
    g0, sb_prev = ca.MX.sym("g0", nf), ca.MX.sym("sb_prev", nf)
    u_sent = ca.MX.sym("u_sent", 3 + nf)
    gc, mix = ca.MX.sym("guard", len(GUARD_CONSTANTS)), ca.MX.sym("mix", 3, nf)
    U = ca.MX.sym("U", n)
    pv = ca.MX.sym("preview", 2, p)
    y, off, res = ca.MX.sym("y", 2), ca.MX.sym("offset", 2), ca.MX.sym("residual", 2)
    up = ca.MX.sym("u_prev", 3 + nf)
    lam, cth = ca.MX.sym("lam", 3), ca.MX.sym("cth", 3)
    lam_g, cth_g = ca.MX.sym("lam_g", 3), ca.MX.sym("cth_g", 3)
    gm, gm_g = ca.MX.sym("gm", 3, nf), ca.MX.sym("gm_g", 3, nf)
    stages = ca.MX.sym("stages", stage_rows(N), p)
    c = ca.MX.sym("consts", 4)
    w, r = ca.MX.sym("w", 2), ca.MX.sym("r", 4)
    par = ca.MX.sym("p", static.size1_in(1))
    ta, alpha = c[0], c[3]
    # the guard copy: advanced with the applied input, its fan speed bound as gain fraction
    Tg0, sb, limit = guard_advance(Tg_prev, sb_prev, u_sent, gc, mix)
    gg0 = ca.fmin(ca.fmax(sb, 0.0), 1.0) ** gc[21]
    # output disturbance: measured minus modelled top view now, low-pass filtered
    z0 = static(T0, par)[1]
    z_meas = ca.vertcat(y[0] * ca.cos(y[1]), y[0] * ca.sin(y[1]))
    res_new = ca.if_else(alpha > 0, res + alpha * (z_meas - z0 - off - res), res)
    bias = off + res_new
    ref = ca.vertcat(pv[0, :] * ca.cos(pv[1, :]), pv[0, :] * ca.sin(pv[1, :]))
    zeros = ca.MX.zeros(6 * N)
    xm, xg = ca.vertcat(T0 - ta, zeros), ca.vertcat(Tg0 - ta, zeros)
    c3 = c[:3]
    Ts, es, Js, As, ubs = [], [], [], [], []
    for k in range(p):
        xm, xg, Tk, ek, Jk, Ak, ubk = st(xm, xg, stages[:, k], ref[:, k], U, g0, gg0, lam,
                                         cth, lam_g, cth_g, gm, gm_g, c3, w, bias, par)
        Ts.append(Tk)
        es.append(ek)
        Js.append(Jk)
        As.append(Ak)
        ubs.append(ubk)
    e = ca.vertcat(*es)
    JT = ca.horzcat(*Js)  # (n, 2p)
    J = JT.T
    r0 = e - ca.mtimes(J, U)
    prev = ca.vertcat(r[:3] * up[:3], ca.MX.zeros(3 * N - 3), r[3] * up[3:],
                      ca.MX.zeros(nf * (N - 1)))
    g = 2 * ca.mtimes(JT, r0) - 2 * prev
    cost = ca.dot(e, e)
    f = ca.Function(f"fan_nmpc_step_p{p}_n{N}_f{nf}",
                    [T0, g0, Tg_prev, sb_prev, u_sent, U, pv, y, off, res, up, lam, cth,
                     lam_g, cth_g, gm, gm_g, stages, c, w, r, gc, mix, par],
                    [J, g, ca.horzcat(*As), ca.vertcat(*ubs), ca.horzcat(*Ts), cost, bias,
                     res_new, Tg0, sb, limit],
                    list(FAN_STEP_INPUTS), list(FAN_STEP_OUTPUTS))
    if not compiled:
        return f
    # -O3: 7 % faster than -O2 here, the same results to the last bit (measured)
    return compile_functions(f"tcawrist_{f.name()}", [f], flags=("-O3",))[f.name()]
