"""Per-step solve time of the NMPC against generic solvers on the same problem.

Runs one closed loop (2.5 deg circle, 60 s period, plant = model = ``paper``, RK4 plant)
per solver and horizon, and prints median / p95 / max of the controller's time per step
(``StepRecord.solve_time_s``: the whole call, Python included), the ratio of medians to
ours, and the top-view tracking RMSE, which must agree between the solvers (same OCP).

Solvers, all on the identical OCP (quasi-static model, 1 s grid, same cost, bounds,
T_max, estimator, output-disturbance filter; only ``solve_ocp`` differs):

* ours: condensed Gauss-Newton SQP, real-time iteration (one QP per step, DAQP);
* ours-SQP: the same, iterated to convergence (at most 10 iterations);
* ipopt: CasADi + IPOPT on the multiple-shooting NLP (moves and temperatures as
  variables, shooting constraints, exact Hessian), warm-started from the shifted plan;
* slsqp: scipy SLSQP, single shooting over the moves, finite-difference gradients; so
  slow that it runs only the first ``--slsqp-steps`` steps (its tracking is compared
  with ours over the same steps);
* acados SQP-RTI: skipped with the reason printed (see ``ACADOS_SKIP``).

Usage::

    python benchmarks/nmpc_speed.py                 # 60 s loops, horizons 20, 30, 50
    python benchmarks/nmpc_speed.py --duration 120 --slsqp-steps 40
"""

from __future__ import annotations

import argparse
import math
import os
import time

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from tcawrist import params
from tcawrist.control.base import Reference
from tcawrist.control.nmpc import NmpcConfig, NmpcController, OcpSolution
from tcawrist.control.nmpc_model import static_symbolic
from tcawrist.model import WristModel
from tcawrist.sim import SimulatedPlant

DT = 0.1
ACADOS_SKIP = (
    "acados (c) skipped: `pip install comma-deps-acados` installs, but the wheel vendors "
    "its own casadi build into site-packages/casadi, overwriting the project's casadi 3.8 "
    "(tcawrist's model then fails to build: 'Mismatching number of output names'); it was "
    "uninstalled and casadi 3.8 reinstalled.")


class IpoptController(NmpcController):
    """Same controller; the OCP solved as a multiple-shooting NLP by IPOPT."""

    def __init__(self, model: WristModel, config: NmpcConfig, dt: float = DT) -> None:
        super().__init__(model, config, dt)
        o = self.ocp
        p, N = o.p, o.N
        U = ca.SX.sym("U", 3, N)
        X = ca.SX.sym("X", 3, p)  # temperatures at stages 1..p
        T0, R, up, d, ub = (ca.SX.sym("T0", 3), ca.SX.sym("R", 2, p), ca.SX.sym("up", 3),
                            ca.SX.sym("d", 2), ca.SX.sym("ub", 3, p))
        th = o.thermal
        f = static_symbolic().map(p)
        _, Z, _ = f(X, ca.repmat(ca.DM(model.p), 1, p))
        w = ca.DM(o.w)
        J = 0
        g = []
        Tk = T0
        for k in range(p):
            uk = U[:, min(k, N - 1)]
            g.append(X[:, k] - th.step_sym(Tk, uk))  # shooting gap
            Tk = X[:, k]
            e = w * (Z[:, k] + d - R[:, k])
            J += ca.dot(e, e) + ca.dot(ca.DM(self.config.s_weight) * uk, uk)
        for j in range(N):
            du = U[:, j] - (up if j == 0 else U[:, j - 1])
            J += ca.dot(ca.DM(self.config.r_weight) * du, du)
        wv = ca.vertcat(ca.vec(U), ca.vec(X))
        pv = ca.vertcat(T0, ca.vec(R), up, d, ca.vec(ub))
        self._nlp = ca.nlpsol("ms", "ipopt", {"x": wv, "f": J, "g": ca.vertcat(*g), "p": pv},
                              {"ipopt.print_level": 0, "print_time": False,
                               "ipopt.sb": "yes", "ipopt.tol": 1e-8})
        self._n_u = 3 * N
        self._lam = None

    def solve_ocp(self, T, U, ref, u_prev, bias, start) -> OcpSolution:  # noqa: D102
        o = self.ocp
        X0 = o.temperatures(T, U)
        ub = np.maximum(o.max_temperature, o.free_response(T))
        pv = np.concatenate([T, ref.ravel(), u_prev, bias, ub.ravel()])
        x0 = np.concatenate([U.ravel(), X0.ravel()])
        lbx = np.concatenate([np.zeros(self._n_u), np.full(3 * o.p, -np.inf)])
        ubx = np.concatenate([np.full(self._n_u, o.max_power), ub.ravel()])
        sol = self._nlp(x0=x0, p=pv, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        st = self._nlp.stats()
        if not st["success"]:
            raise RuntimeError(f"ipopt: {st['return_status']}")
        x = np.asarray(sol["x"]).ravel()
        Um = x[:self._n_u].reshape(o.N, 3)
        z, _ = o.static(x[self._n_u:].reshape(o.p, 3))
        return OcpSolution(moves=Um, top_view=z + bias, iterations=int(st["iter_count"]),
                           sqp_iterations=int(st["iter_count"]), cost=float(sol["f"]))


class SlsqpController(NmpcController):
    """Same controller; single shooting over the moves, SLSQP with finite differences."""

    def solve_ocp(self, T, U, ref, u_prev, bias, start) -> OcpSolution:  # noqa: D102
        o = self.ocp
        ub = np.maximum(o.max_temperature - o.free_response(T), 0.0).ravel()
        res = minimize(lambda x: o.cost(T, x, ref, u_prev, bias), U.ravel(), method="SLSQP",
                       bounds=[(0.0, o.max_power)] * (3 * o.N),
                       constraints=[{"type": "ineq", "fun": lambda x: ub - o.G @ x}],
                       options={"maxiter": 200, "ftol": 1e-10})
        if not res.success:
            raise RuntimeError(f"slsqp: {res.message}")
        Um = res.x.reshape(o.N, 3)
        z, _ = o.static(o.temperatures(T, Um))
        return OcpSolution(moves=Um, top_view=z + bias, iterations=int(res.nit),
                           sqp_iterations=int(res.nit), cost=float(res.fun))


def reference(t: float) -> tuple[float, float]:
    """2.5 deg circle, 60 s period."""
    return math.radians(2.5), (2 * math.pi * t / 60.0) % (2 * math.pi)


def closed_loop(controller: NmpcController, model: WristModel, steps: int) -> dict:
    """Run ``steps`` periods; return solve times (s), top-view errors (deg), statuses."""
    plant = SimulatedPlant(model, dt=DT, method="rk4")
    meas = plant.reset()
    controller.reset()
    times, errs, bad = [], [], 0
    for i in range(steps):
        t = i * DT
        pv = np.array([reference(t + s) for s in controller.preview_times])
        rec = controller(t, meas, Reference(*reference(t), preview=pv))
        times.append(rec.solve_time_s)
        bad += rec.status.value != "ok"
        x = plant.state
        th, ph = reference(t)
        errs.append(math.degrees(math.hypot(x[0] * math.cos(x[1]) - th * math.cos(ph),
                                            x[0] * math.sin(x[1]) - th * math.sin(ph))))
        meas = plant.step(rec.u)
    return {"times": np.array(times), "errs": np.array(errs), "fallbacks": bad}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="closed-loop length (s)")
    ap.add_argument("--horizons", type=int, nargs="+", default=[20, 30, 50],
                    help="prediction steps p (1 s grid; 30 is the default)")
    ap.add_argument("--control-steps", type=int, default=10, help="control horizon N")
    ap.add_argument("--slsqp-steps", type=int, default=30, help="steps run with SLSQP")
    ap.add_argument("--tolerance-deg", type=float, default=0.01,
                    help="allowed difference of tracking RMSE to ours")
    args = ap.parse_args()
    model = WristModel(params.load("paper"))
    steps = round(args.duration / DT)
    print(f"closed loop: 2.5 deg circle, 60 s period, {args.duration:g} s ({steps} steps), "
          f"plant = model = paper; grid 1 s, N = {args.control_steps}; "
          f"one core: OMP/OPENBLAS threads = {os.environ.get('OPENBLAS_NUM_THREADS', '?')}")
    print(ACADOS_SKIP)
    rows = []
    ok = True
    for p in args.horizons:
        cfg = NmpcConfig(prediction_steps=p, control_steps=min(args.control_steps, p),
                         timeout_s=10.0)
        sqp = NmpcConfig(prediction_steps=p, control_steps=min(args.control_steps, p),
                         timeout_s=10.0, sqp_iterations=10, sqp_tolerance=1e-6)
        solvers = [("ours (RTI)", NmpcController(model, cfg), steps),
                   ("ours (SQP)", NmpcController(model, sqp), steps),
                   ("ipopt (MS)", IpoptController(model, cfg), steps),
                   ("slsqp (SS, FD)", SlsqpController(model, cfg), args.slsqp_steps)]
        res = {}
        for name, ctl, n in solvers:
            t0 = time.perf_counter()
            res[name] = closed_loop(ctl, model, n)
            res[name]["wall"] = time.perf_counter() - t0
            res[name]["n"] = n
        base = res["ours (RTI)"]
        for name, r in res.items():
            ms = 1e3 * r["times"]
            n = r["n"]
            late = slice(n // 2, None) if n == steps else slice(None)
            rmse = float(np.sqrt(np.mean(r["errs"][late] ** 2)))
            ref_rmse = float(np.sqrt(np.mean(base["errs"][:n][late] ** 2)))
            agree = abs(rmse - ref_rmse) <= args.tolerance_deg
            ok &= agree or name == "ours (RTI)"
            rows.append((p, name, n, np.median(ms), np.percentile(ms, 95), np.percentile(ms, 99),
                         ms.max(), np.median(ms) / np.median(1e3 * base["times"]), rmse,
                         ref_rmse, agree, r["fallbacks"]))
    print()
    print(f"{'p':>3} {'solver':<15} {'steps':>5} {'median':>8} {'p95':>8} {'p99':>8} "
          f"{'max':>8} {'ratio':>8} {'RMSE':>7} {'ours':>7} {'same':>5} {'fb':>3}")
    print(f"{'':>3} {'':<15} {'':>5} {'ms':>8} {'ms':>8} {'ms':>8} {'ms':>8} "
          f"{'x ours':>8} {'deg':>7} {'deg':>7}")
    for r in rows:
        print(f"{r[0]:>3} {r[1]:<15} {r[2]:>5} {r[3]:>8.3f} {r[4]:>8.3f} {r[5]:>8.3f} "
              f"{r[6]:>8.3f} {r[7]:>8.1f} {r[8]:>7.3f} {r[9]:>7.3f} {str(r[10]):>5} "
              f"{r[11]:>3}")
    print()
    print("RMSE: top-view tracking error over the second half of the loop (SLSQP: over its "
          f"{args.slsqp_steps} steps, 'ours' over the same steps); same: |RMSE - ours| <= "
          f"{args.tolerance_deg} deg; fb: fallbacks.")
    print("all solvers agree" if ok else "SOLVERS DISAGREE")


if __name__ == "__main__":
    main()
