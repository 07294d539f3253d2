"""The least largest error of the 15° circle on the `calibrated` twin with fans.

The twin's own physical limit of docs/fans.md, section 8.

Per frequency, an offline optimal control problem over one period of the bandwidth circle
(``theta = 15°``, ``phi = 2 pi f t``): minimise the largest top-view error at the grid
points (``control/metrics.py``; an epigraph variable) subject to the plant's full dynamics,
``0 <= P_i <= P_max``, fan duties in [0, 1], ``T_i <= T_max`` and the whole state (pose,
rates, temperatures, fan speeds) periodic. The plant: ``twin_of(calibrated, [fan] max_gain
= --gain)`` (per-TCA spread, joint friction, smooth in the model, convection growth
``kappa``, the twin's fan spread and 5 % coupling, the fans' spin-up lag); as a check also
the nominal plant.

**Discretisation.** ``N = round(laps / (f dt))`` input intervals of ``h = laps / (f N)``, held
(within 0.5 % of the controller's 0.1 s; ``--laps 3`` at 0.12 Hz: exactly 0.1 s). The ODE
is the model's own CasADi expressions (``model.wrist.symbolic``, which the plant's RK4 and
DAE are compiled from; constants a parameter: one JIT-compiled solver per frequency for both
plants) on 3 Radau points per collocation interval, ``--elements`` of them per input
interval (RK4 at the plant's 5 ms costs ~10 times more per Hessian); ``T <= T_max`` at every
point. Each IPOPT iterate's inputs are **simulated on the plant's integrator** (RK4, 5 ms,
as ``SimulatedPlant``) for ``--check`` periods from its initial state; of those within
``T_max`` whose last period closes (to 1e-4 of the state scales), the least largest error
there is kept and reported (the fan law's kink at a speed of 1e-3, ``model/fan.py``, trips
IPOPT's dual infeasibility: solves often end at the iteration limit).

**Limits.** A local optimum of a nonconvex problem: an *achievable* error, an upper bound on
the least one, which the audit LP's relaxation (``analysis/fans.py``) bounds from below.
Warm starts (best kept): the ``nmpc-fans`` closed loop's second lap on the same plant, its
mean input held, the previous frequency's optimum, for the twin the nominal optimum. The
periodic cycle stands for the criterion's second lap after the 30 s hold, which need not be
periodic (given time to reach the cycle's start, it can only do as well or better).

Usage::

    python scripts/fan_twin_optimum.py [--gain 1.5] [--freqs 0.105,0.11,0.12,0.13]
        [--elements 2] [--check 3] [--laps 1] [--plants nominal,twin]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import casadi as ca
import numpy as np

from tcawrist.control.fan_guard import FanGuard
from tcawrist.control.loop import run_closed_loop
from tcawrist.control.metrics import tracking_metrics
from tcawrist.experiments.scenario import ControllerKind, Scenario, twin_of
from tcawrist.experiments.tracking import LEAD_IN_S
from tcawrist.model.compiled import compiler_available
from tcawrist.model.lagrangian import Coords
from tcawrist.model.wrist import WristModel, symbolic
from tcawrist.params import FanParams, load
from tcawrist.sim.integrators import IntervalIntegrator

THETA = math.radians(15.0)
DT = 0.1  # s, the controller's period
SUB_S = 0.005  # s, the plant's RK4 substep (SimulatedPlant: 20 per 0.1 s)
ERR_SCALE = 0.01  # rad, scale of the epigraph variable
DEGREE = 3  # Radau collocation points per interval


def ode(model: WristModel) -> ca.Function:
    """``(x, u, p) -> dx/dt``: the model's CasADi expressions (``p``: ``model.p_full``)."""
    s = symbolic(model.variant)
    return ca.Function("ode", [s.expr.x, s.expr.u, s.pvec], [s.expr.xdot], {"cse": True})


def topview(x: ca.MX) -> ca.MX:
    """Top-view points ``theta (cos phi, sin phi)`` of tilt states (columns)."""
    rho = ca.sqrt(x[0, :] ** 2 + x[1, :] ** 2)
    return ca.vertcat(2 * ca.asin(rho) / rho * x[0, :], 2 * ca.asin(rho) / rho * x[1, :])


def affine(o: np.ndarray, s: np.ndarray, z: ca.MX) -> ca.MX:
    """``o + s z`` row by row (scaled decision variables to physical units)."""
    return ca.repmat(ca.DM(o), 1, z.shape[1]) + ca.repmat(ca.DM(s), 1, z.shape[1]) * z


def periodic_run(model: WristModel, f: float, laps: int, U: np.ndarray, xi0: np.ndarray,
                 periods: int, elements: int = 1) -> tuple[np.ndarray, float]:
    """Simulate ``periods`` periods (of ``laps`` laps) of the inputs ``U`` (n, n_u) on the
    plant's integrator: the last period's states (n elements + 1, n_x; model coordinates)
    at the ``elements`` steps of each input interval, and its largest error at the grid
    points."""
    n, ne = U.shape[0], U.shape[0] * elements
    h = laps / (f * ne)
    integ = IntervalIntegrator(model, h, "rk4", max(1, round(h / SUB_S)))
    X = integ.run(xi0, np.tile(np.repeat(U, elements, axis=0), (periods, 1)))
    X = np.vstack([xi0[None, :] if periods == 1 else X[-ne - 1], X[-ne:]])
    xp = model.to_polar(X[:-1:elements])
    ph = 2 * math.pi * laps * np.arange(n) / n
    m = tracking_metrics(xp[:, 0], xp[:, 1], np.full(n, THETA), np.mod(ph, 2 * math.pi))
    return X, m.topview_me


class CircleOcp:
    """The OCP of ``laps`` laps of the circle at ``f`` Hz, periodic, on ``n`` input
    intervals of ``elements`` collocation intervals each; built (and JIT-compiled) once,
    solved for any parameter set of the model's variant (``p_full`` is a parameter)."""

    def __init__(self, model: WristModel, f: float, laps: int, n: int,
                 elements: int) -> None:
        p = model.params
        self.f, self.laps, self.elements, nx, nu = f, laps, elements, model.n_x, model.n_u
        ne = n * elements
        T_amb = p.environment.ambient_C
        self.T_max = T_max = p.supply.max_temperature_C
        self.sx = np.array([0.1] * 4 + [100.0] * 3 + [1.0] * (nx - 7))
        self.ox = np.array([0.0] * 4 + [T_amb] * 3 + [0.0] * (nx - 7))
        self.su = np.array([p.max_power_W] * 3 + [1.0] * (nu - 3))
        pts = ca.collocation_points(DEGREE, "radau")
        self.tau, C = np.append(0.0, pts), np.asarray(ca.collocation_coeff(pts)[0])
        self.opti = opti = ca.Opti()
        self.Z, self.Zc = opti.variable(nx, ne), [opti.variable(nx, ne) for _ in range(DEGREE)]
        self.V, self.e2, self.P = opti.variable(nu, n), opti.variable(), opti.parameter(
            model.p_full.size)
        self.X = X = affine(self.ox, self.sx, self.Z)
        Xn = ca.horzcat(X[:, 1:], X[:, :1])  # x at each element's end, periodic
        Xc = [affine(self.ox, self.sx, z) for z in self.Zc]
        self.U = affine(0 * self.su, self.su, self.V)
        Ue = ca.horzcat(*[self.U[:, k // elements] for k in range(ne)])
        isx = ca.repmat(ca.DM(1.0 / self.sx), 1, ne)
        fm = ode(model).map("odes", "serial", ne * DEGREE, [2], [])
        F = fm(ca.horzcat(*Xc), ca.repmat(Ue, 1, DEGREE), self.P)
        h = laps / (f * ne)
        for j in range(DEGREE):
            dx = C[0, j] * X + sum(C[r + 1, j] * Xc[r] for r in range(DEGREE))
            opti.subject_to(ca.vec((h * F[:, j * ne:(j + 1) * ne] - dx) * isx) == 0)
        opti.subject_to(ca.vec((Xc[-1] - Xn) * isx) == 0)
        ph = 2 * math.pi * laps * np.arange(n) / n
        d = topview(X[:, ::elements]) - THETA * np.vstack([np.cos(ph), np.sin(ph)])
        opti.subject_to(ca.sum1(d**2).T / ERR_SCALE**2 <= self.e2)
        for z in [self.Z, *self.Zc]:
            opti.subject_to(opti.bounded(0.0, z[4:7, :], (T_max - T_amb) / 100.0))
            opti.subject_to(opti.bounded(0.0, z[7:, :], 1.0))
        opti.subject_to(opti.bounded(0.0, ca.vec(self.V), 1.0))
        opti.minimize(self.e2)
        jit = ({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"]}}
               if compiler_available() else {})
        # the fan law's kink (module docstring): also end once feasible and settled
        opti.solver("ipopt", {"print_time": False, "detect_simple_bounds": True, **jit},
                    {"max_iter": 300, "tol": 1e-7, "print_level": 0, "sb": "yes",
                     "mu_strategy": "adaptive", "acceptable_tol": 1e20,
                     "acceptable_constr_viol_tol": 1e-6, "acceptable_compl_inf_tol": 1e-4,
                     "acceptable_obj_change_tol": 1e-5, "acceptable_iter": 10})

    def solve(self, model: WristModel, U0: np.ndarray, xi0: np.ndarray,
              check: int) -> dict:
        """Solve from the inputs ``U0`` (n, n_u) and state ``xi0`` (their periodic cycle on
        the plant's integrator is the initial guess). Every iterate's inputs are simulated
        (``check`` periods from its initial state) and the best simulated one is kept."""
        opti, f, E, sx, ox = self.opti, self.f, self.elements, self.sx, self.ox
        X0, _ = periodic_run(model, f, self.laps, U0, xi0, 4, E)
        opti.set_value(self.P, model.p_full)
        opti.set_initial(self.Z, ((X0[:-1] - ox) / sx).T)
        for j, z in enumerate(self.Zc):
            xg = X0[:-1] + self.tau[j + 1] * (X0[1:] - X0[:-1])
            opti.set_initial(z, ((xg - ox) / sx).T)
        opti.set_initial(self.V, (U0 / self.su).T)
        opti.set_initial(self.e2, 1.0)
        best = {"err": math.inf}

        def keep(i: int, strict: bool = True) -> None:
            U = np.clip(np.asarray(opti.debug.value(self.U)).T, 0.0, self.su)
            x0 = np.asarray(opti.debug.value(self.X))[:, 0]
            try:
                Xs, err = periodic_run(model, f, self.laps, U, x0, check, E)
            except RuntimeError:  # an iterate the integrator cannot follow
                return
            hot = np.max(model.to_polar(Xs)[:, 4:7]) > self.T_max + 1e-3
            steady = np.max(np.abs(Xs[-1] - Xs[0]) / sx) < 1e-4
            if err < best["err"] and (not strict or (steady and not hot)):
                best.update(err=err, U=U, X=Xs, e2=float(opti.debug.value(self.e2)), i=i)

        opti.callback(keep)
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
        except RuntimeError:
            sol = opti.debug
        keep(-1, strict="X" in best)  # none feasible and steady: the last, as it is
        st, Xs = sol.stats(), best["X"]
        return {"U": best["U"], "xi0": Xs[-1], "err": best["err"],
                "ocp_err": ERR_SCALE * math.sqrt(max(best["e2"], 0.0)),
                "T": float(np.max(model.to_polar(Xs)[:, 4:7])),
                "s": time.perf_counter() - t0, "iters": int(st["iter_count"]), "at": best["i"],
                "status": st["return_status"],
                "drift": float(np.max(np.abs((Xs[-1] - Xs[0]) / sx)))}


def closed_loop_start(p, plant, model: WristModel, f: float, laps: int, n: int
                      ) -> tuple[np.ndarray, np.ndarray, float]:
    """``nmpc-fans`` on ``plant`` (None: the twin of ``p``), the bandwidth run with ``laps``
    laps after the first: their inputs on the grid, the state at their start (fan speeds at
    the duties) and the largest error over them (``laps = 1``: the criterion)."""
    sc = Scenario(model=p, plant=plant, controller=ControllerKind.NMPC_FANS,
                  trajectory="bandwidth", lead_in_s=LEAD_IN_S,
                  trajectory_options=(("theta_deg", 15.0), ("frequency_hz", f),
                                      ("cycles", 1.0 + laps)))
    ctrl, plant_, ref, x0 = sc.build()
    guard = FanGuard.for_model_error(sc.model_params(), sc.dt_s, 0.0)
    res = run_closed_loop(ctrl, plant_, ref, sc.run_duration_s, x0=x0, guard=guard)
    t = res.t - LEAD_IN_S - 1.0 / f
    rows = np.searchsorted(t, np.arange(n) * laps / (f * n) + 1e-9, side="right") - 1
    x = np.concatenate([res.x[rows[0]], res.u[rows[0] - 1, 3:]])
    return (res.u[rows].copy(), model.to_internal(x),
            res.metrics_from(LEAD_IN_S + 1.0 / f).topview_me)


def main() -> None:
    """Solve and print."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain", type=float, default=1.5, help="[fan] max_gain")
    ap.add_argument("--freqs", default="0.105,0.11,0.12,0.13", help="frequencies (Hz)")
    ap.add_argument("--elements", type=int, default=2,
                    help="collocation intervals per input interval")
    ap.add_argument("--check", type=int, default=3, help="periods of the simulated check")
    ap.add_argument("--laps", type=int, default=1,
                    help="laps per period (3 at 0.12 Hz: 250 intervals of exactly 0.1 s)")
    ap.add_argument("--plants", default="nominal,twin",
                    help="of nominal, twin and still (the twin without friction and kappa: "
                         "the plant of scripts/fan_twin_gap.py's perfect-model runs)")
    a = ap.parse_args()
    p = load("calibrated").replace(fan=FanParams(max_gain=a.gain))
    tw = twin_of(p)
    still = dataclasses.replace(p, name="twin spread", fan=tw.fan, twin=dataclasses.replace(
        tw.twin, joint_friction_N_m=0.0, convection_per_K=0.0))
    plants = {"nominal": p, "twin": tw, "still": still}
    names = a.plants.split(",")
    if not set(names) <= set(plants):
        ap.error(f"--plants: each of nominal, twin, still, got {a.plants!r}")
    models = {name: WristModel(plants[name]) for name in names}
    assert all(m.coords is Coords.TILT for m in models.values())
    variant = WristModel(p)  # the OCP's variant (the plants differ in constants only)
    best: dict[tuple[str, float], dict] = {}
    rows, prev = [], None
    print(f"calibrated, [fan] g_max = {a.gain:g}; 15 deg circle, periodic optimum; per warm "
          f"start: OCP value / simulated (deg), hottest TCA (C), best iterate / iterations, "
          f"seconds (the first solve of a frequency includes the JIT compile)")
    try:
        freqs = [float(v) for v in a.freqs.split(",")]
    except ValueError:
        ap.error(f"--freqs: comma-separated frequencies in Hz, got {a.freqs!r}")
    if not all(0.0 < f <= 1.0 for f in freqs):
        ap.error(f"--freqs: each in (0, 1] Hz, got {a.freqs!r}")
    if a.elements < 1 or a.check < 1 or a.laps < 1:
        ap.error("--elements, --check and --laps must be >= 1")
    for f in freqs:
        n = round(a.laps / (f * DT))
        ocp = CircleOcp(variant, f, a.laps, n, a.elements)
        for name, model in models.items():
            plant = {"nominal": p, "twin": None, "still": still}[name]
            U, xi, cl = closed_loop_start(p, plant, model, f, a.laps, n)
            starts = {"nmpc-fans closed loop": (U, xi),
                      "its mean input": (np.tile(U.mean(axis=0), (n, 1)), xi)}
            for label, key in ((f"optimum at {prev} Hz", (name, prev)),
                               ("nominal optimum", ("nominal", f))):
                if key in best and key != (name, f):  # its inputs by phase
                    o = best[key]
                    starts[label] = (o["U"][np.arange(n) * len(o["U"]) // n], o["xi0"])
            runs = []
            for label, (U0, x0) in starts.items():
                runs.append(r := ocp.solve(model, U0, x0, a.check))
                print(f"  {f:.3f} Hz {name:7s} from {label:22s} "
                      f"{math.degrees(r['ocp_err']):5.2f} / {math.degrees(r['err']):5.2f}  "
                      f"{r['T']:5.1f}  {r['at']:3d}/{r['iters']:3d} {r['status']:28s} "
                      f"{r['s']:6.1f} s  drift {r['drift']:.0e}", flush=True)
            b = best[name, f] = min(runs, key=lambda r: r["err"])
            rows.append((f, name, n, cl, b, sum(r["s"] for r in runs)))
        prev = f
    print("\nfrequency  plant    N   h (s)   nmpc-fans  optimum (deg)  hottest (C)  solves (s)")
    for f, name, n, cl, b, s in rows:
        print(f"  {f:.3f}   {name:7s} {n:3d}  {a.laps / (f * n):.4f}   {math.degrees(cl):5.2f}"
              f"       {math.degrees(b['err']):5.2f}        {b['T']:6.1f}      {s:6.1f}")


if __name__ == "__main__":
    main()
