"""Per-step time of the default NMPC (with its estimator) against acados and other solvers.

Runs one closed loop (2.5 deg circle, 60 s period, plant = model = ``paper``, RK4 plant)
per solver and horizon, and prints median / p95 / p99 / max of the controller's time per
step (``StepRecord.solve_time_s``: the whole call, Python and estimator included), the
ratio of medians to ours, the largest difference of the inputs sent from ours (W), and the
top-view tracking RMSE, which must agree between the solvers (same OCP); then the issue's
goals for the default controller against tuned acados, met or not, with the ratios.

"Ours" is the product's default NMPC, ``make_controller("nmpc")`` (``nmpc-adaptive``: the
EKF that learns the conductance and thermal-mass scales, the prediction model rescaled
with them), with its configuration; every other row uses that configuration and changes
one thing. All solve the identical OCP (quasi-static model, 1 s grid, same cost, bounds,
T_max, estimator, output-disturbance filter; only the solver differs, except the rows that
name another estimator):

* ours: condensed Gauss-Newton SQP, real-time iteration: one compiled call for the QP's
  data (``CondensedOcp.step_qp``), one BLAS product for its Hessian, one QP through the
  ``daqp`` package (workspace kept between steps);
* ours (numpy condensing): the same QPs built by ``CondensedOcp.qp`` (numpy around the
  compiled pose map) through ``solve_ocp``, the step before the one-call condensing;
* ours (recording): ours with ``record_prediction=True`` (prediction, predicted
  temperatures, cost in the ``StepRecord``);
* ours (numpy EKF): ours with the estimator's numpy update (``ThermalEkf(compiled=False)``,
  the reference of the compiled one the product runs);
* ours (casadi DAQP): the QP through CasADi's conic interface (rebuilt every step);
* ours (paper, open loop) / ours (EKF): the paper's open-loop temperature estimate / the
  EKF without the thermal-mass scale, instead of the adaptive estimator;
* ours (SQP): iterated to convergence (at most 10 iterations);
* ipopt: CasADi + IPOPT on the multiple-shooting NLP (moves and temperatures as
  variables, shooting constraints, exact Hessian), warm-started from the shifted plan;
* slsqp: scipy SLSQP, single shooting over the moves, finite-difference gradients; so
  slow that it runs only the first ``--slsqp-steps`` steps (its tracking is compared
  with ours over the same steps);
* with ``--acados``: acados SQP-RTI (``acados_rti.AcadosController``: 10 stages, the held
  tail folded into the terminal cost and constraints) with the same estimator, tuned
  (HPIPM SPEED_ABS, Cython wrapper) and out of the box, in a worker process of the
  separate environment that ``acados_env.py`` builds (``.bench-venv/acados``; acados'
  wheel would replace the project's casadi). If it cannot be built, the reason is
  printed. The worker also runs ours in lockstep beside acados (``ours (default) beside
  tuned``: both on their own plants, in turns of 10 steps, :func:`lockstep`): the same
  moments of machine load for both, so the goal's ratio is taken from that pair. Ours
  runs once more after acados ("again") to bracket the load.

acados is built with the model's nominal thermal constants; the adaptive estimator's
scales stay within the 1 % that triggers a rescaling here (plant = model), which the
worker checks, so both solve the same QP every step.

``--profile`` adds where the time of our step goes (per-step medians of the estimator,
the one-call condensing and within it the compiled function, the QP solve and the rest,
by timers around each call).

Usage::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 taskset -c 1 python benchmarks/nmpc_speed.py \
        --horizons 30 --no-ipopt --acados --profile --rounds 3    # the goals' run
    python benchmarks/nmpc_speed.py --horizons 30 --duration 20 --slsqp-steps 10
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from tcawrist import params
from tcawrist.control.base import Reference
from tcawrist.control.nmpc import (
    NmpcConfig,
    NmpcController,
    OcpSolution,
    QpSolver,
    make_estimator,
)
from tcawrist.control.nmpc_model import static_symbolic
from tcawrist.model import WristModel
from tcawrist.sim import SimulatedPlant

DT = 0.1
HERE = Path(__file__).resolve().parent
#: acados variants of ``acados_rti.py`` and their row names
ACADOS_VARIANTS = {"tuned": "acados RTI tuned", "default": "acados RTI oob"}
#: issue 12's goals for the default NMPC with its estimator, one core
GOAL_MEDIAN_MS, GOAL_P99_MS, GOAL_ACADOS_RATIO = 0.15, 1.0, 1.5
#: the row every ratio and input difference refers to
OURS = "ours (default)"
#: the row of the estimator's numpy update (the reference of the compiled one)
PROPOSAL = "ours (numpy EKF)"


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


class NumpyCondensingController(NmpcController):
    """Same controller; each QP built by ``CondensedOcp.qp`` (numpy around the compiled
    pose map) and solved by ``NmpcController.solve_ocp``: the step before the one-call
    condensing (an overridden ``solve_ocp`` takes that path)."""

    def solve_ocp(self, T, U, ref, u_prev, bias, start) -> OcpSolution:  # noqa: D102
        return super().solve_ocp(T, U, ref, u_prev, bias, start)


def reference(t: float) -> tuple[float, float]:
    """2.5 deg circle, 60 s period."""
    return math.radians(2.5), (2 * math.pi * t / 60.0) % (2 * math.pi)


def closed_loop(controller: NmpcController, model: WristModel, steps: int) -> dict:
    """Run ``steps`` periods; return solve times (s: ``StepRecord.solve_time_s``, wall
    clock), the CPU time of each call (s: ``time.thread_time``, which leaves out the time
    the thread was not running, i.e. preemption by other processes), top-view errors (deg),
    inputs (W), fallbacks."""
    return lockstep([controller], model, steps)[0]


def lockstep(controllers: list[NmpcController], model: WristModel, steps: int,
             block: int = 10) -> list[dict]:
    """:func:`closed_loop` of several controllers, each on its own plant, advanced together
    in blocks of ``block`` steps (the controllers take turns in going first), so that the
    machine's load falls on all of them alike; within a block a controller runs alone (its
    caches are its own, as in a real loop)."""
    plants = [SimulatedPlant(model, dt=DT, method="rk4") for _ in controllers]
    meas = [plant.reset() for plant in plants]
    for c in controllers:
        c.reset()
    logs = [{"times": [], "cpu": [], "errs": [], "u": [], "fallbacks": 0}
            for _ in controllers]
    order = list(range(len(controllers)))
    for b, i0 in enumerate(range(0, steps, block)):
        for k in order if b % 2 == 0 else order[::-1]:
            controller, plant, log = controllers[k], plants[k], logs[k]
            for i in range(i0, min(i0 + block, steps)):
                t = i * DT
                th, ph = reference(t)
                pv = np.array([reference(t + s) for s in controller.preview_times])
                ref = Reference(th, ph, preview=pv)
                c0 = time.thread_time()
                rec = controller(t, meas[k], ref)
                log["cpu"].append(time.thread_time() - c0)
                log["times"].append(rec.solve_time_s)
                log["u"].append(rec.u)
                log["fallbacks"] += rec.status.value != "ok"
                x = plant.state
                log["errs"].append(math.degrees(math.hypot(
                    x[0] * math.cos(x[1]) - th * math.cos(ph),
                    x[0] * math.sin(x[1]) - th * math.sin(ph))))
                meas[k] = plant.step(rec.u)
    return [{k: (np.array(v) if k != "fallbacks" else v) for k, v in log.items()}
            for log in logs]


def default_config() -> NmpcConfig:
    """The configuration of the product's default NMPC (``make_controller("nmpc")``)."""
    from tcawrist.experiments.scenario import make_controller

    return make_controller("nmpc", params.load("paper"), dt=DT).config


def profile(controller: NmpcController, model: WristModel, steps: int) -> dict[str, float]:
    """Median per-step time (µs) of the parts of our step, timers around each call.

    ``estimator``: the temperature update; ``condensing``: ``CondensedOcp.step_qp`` (the
    compiled call and the Hessian's product); ``compiled``: the compiled call alone
    (disturbance filter, free response, pose map at every stage, Jacobian, gradient,
    bounds), inside the condensing; ``qp``: ``DenseQp.solve``; ``other``: the rest of the
    call (reference, warm start, scale check, clipping, StepRecord). Each timer adds
    ~0.2 µs.
    """
    parts: dict[str, list[float]] = {k: [] for k in ("estimator", "condensing", "compiled",
                                                     "qp")}

    def timed(obj: object, name: str, key: str) -> None:
        f = getattr(obj, name)

        def wrapper(*a, **k):  # noqa: ANN002, ANN003
            t0 = time.perf_counter()
            out = f(*a, **k)
            parts[key].append(time.perf_counter() - t0)
            return out
        setattr(obj, name, wrapper)

    timed(controller.estimator, "update", "estimator")
    timed(controller.ocp, "step_qp", "condensing")
    timed(controller.ocp._step, "evaluate", "compiled")
    timed(controller.qp, "solve", "qp")
    r = closed_loop(controller, model, steps)
    n = len(r["times"])
    per = {k: np.asarray(v) for k, v in parts.items()}
    if any(len(v) != n for v in per.values()):
        raise RuntimeError("profile: expected one estimator update, condensing and QP per step")
    total = r["times"]
    other = total - per["estimator"] - per["condensing"] - per["qp"]
    out = {k: 1e6 * float(np.median(v)) for k, v in per.items()}
    out["other"] = 1e6 * float(np.median(other))
    out["total"] = 1e6 * float(np.median(total))
    return out


# ---------------------------------------------------------------------- acados
def acados_worker(variant: str, config: dict, steps: int, out: Path, build_dir: Path
                  ) -> None:
    """Inside the acados environment: acados' closed loop with ``config``, and ours with
    the same ``config`` in lockstep beside it (:func:`lockstep`), -> ``out``."""
    import acados_rti  # sets up acados' library path (re-executes this command once)

    cfg = NmpcConfig(**{k: tuple(v) if isinstance(v, list) else v
                        for k, v in config.items()})
    model = WristModel(params.load("paper"))
    t0 = time.perf_counter()
    ctl = acados_rti.AcadosController(model, cfg, DT, variant, build_dir)
    build_s = time.perf_counter() - t0
    scales: list[tuple[float, float]] = []
    set_scales = ctl.ocp.set_thermal_scales

    def watch(s: float, m: float) -> bool:  # the OCP acados was built with must not move
        moved = set_scales(s, m)
        if moved:
            scales.append((float(s), float(m)))
        return moved
    ctl.ocp.set_thermal_scales = watch
    r, ours = lockstep([ctl, NmpcController(model, cfg)], model, steps)

    def plain(d: dict) -> dict:
        return {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in d.items()}
    out.write_text(json.dumps({
        "variant": variant, "wrapper": ctl.wrapper, "build_s": build_s,
        "hpipm_mode": "SPEED_ABS" if variant == "tuned" else "BALANCE",
        "rescaled": scales, **plain(r), "ours": plain(ours)}))


def run_acados(variant: str, cfg: NmpcConfig, steps: int) -> dict:
    """acados with ``cfg`` in its own environment, in a worker process (raises on failure)."""
    from acados_env import ENV_DIR, env_python

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp, "acados.json")
        cmd = [str(env_python()), str(Path(__file__).resolve()), "--acados-worker", variant,
               "--worker-config", json.dumps(dataclasses.asdict(cfg)),
               "--worker-steps", str(steps), "--worker-out", str(out),
               "--worker-build-dir", str(ENV_DIR / "build")]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parent / "src"),
                                                           str(HERE)]))
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0 or not out.exists():
            raise RuntimeError(f"acados ({variant}) failed: "
                               + (proc.stdout + proc.stderr)[-1500:])
        res = json.loads(out.read_text())
    if res["rescaled"]:
        raise RuntimeError(f"acados ({variant}): the estimator rescaled the prediction model "
                           f"({res['rescaled'][:3]}), which acados was built without")
    for d in (res, res["ours"]):
        for k in ("times", "cpu", "errs", "u"):
            d[k] = np.asarray(d[k])
    return res


# ---------------------------------------------------------------------- the table
def stats(times_s: np.ndarray) -> tuple[float, float, float, float]:
    """Median, p95, p99, max (ms)."""
    ms = 1e3 * np.asarray(times_s)
    return (float(np.median(ms)), float(np.percentile(ms, 95)), float(np.percentile(ms, 99)),
            float(ms.max()))


def pool(res: dict[str, dict], per_round: list[dict[str, float]], name: str, r: dict,
         n: int) -> None:
    """Add a closed loop's result to ``res`` (times pooled over rounds; the loop is
    deterministic, so inputs and errors are kept from the first) and its median (ms) to
    the current round."""
    if name in res:
        for k in ("times", "cpu"):
            res[name][k] = np.concatenate([res[name][k], r[k]])
    else:
        res[name] = dict(r, n=n)
    per_round[-1][name] = 1e3 * float(np.median(r["times"]))


def verdict(met: bool) -> str:
    """``met`` or ``NOT met``."""
    return "met" if met else "NOT met"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="closed-loop length (s)")
    ap.add_argument("--horizons", type=int, nargs="+", default=[20, 30, 50],
                    help="prediction steps p (1 s grid; 30 is the default)")
    ap.add_argument("--control-steps", type=int, default=10, help="control horizon N")
    ap.add_argument("--slsqp-steps", type=int, default=30, help="steps run with SLSQP")
    ap.add_argument("--tolerance-deg", type=float, default=0.01,
                    help="allowed difference of tracking RMSE to ours")
    ap.add_argument("--tolerance-w", type=float, default=1e-6,
                    help="allowed input difference to ours (W) of the rows that solve the "
                         "same QPs exactly")
    ap.add_argument("--tolerance-acados-w", type=float, default=5e-4,
                    help="allowed input difference to ours (W) of acados (HPIPM's tolerance)")
    ap.add_argument("--acados", action="store_true",
                    help="also acados SQP-RTI (builds .bench-venv/acados if needed)")
    ap.add_argument("--no-ipopt", action="store_true", help="skip IPOPT and SLSQP")
    ap.add_argument("--rounds", type=int, default=1,
                    help="repeat every closed loop this many times, in turn (times pooled; "
                         "the ratios of each round printed)")
    ap.add_argument("--profile", action="store_true",
                    help="where our step's time goes (default config, each horizon)")
    ap.add_argument("--acados-worker", choices=tuple(ACADOS_VARIANTS), help=argparse.SUPPRESS)
    ap.add_argument("--worker-config", help=argparse.SUPPRESS)
    ap.add_argument("--worker-steps", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--worker-build-dir", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.acados_worker:
        acados_worker(args.acados_worker, json.loads(args.worker_config), args.worker_steps,
                      args.worker_out, args.worker_build_dir)
        return
    model = WristModel(params.load("paper"))
    steps = round(args.duration / DT)
    base_cfg = default_config()
    print(f"closed loop: 2.5 deg circle, 60 s period, {args.duration:g} s ({steps} steps), "
          f"plant = model = paper; grid 1 s, N = {args.control_steps}; "
          f"one core: OMP/OPENBLAS threads = {os.environ.get('OPENBLAS_NUM_THREADS', '?')}, "
          f"CPU affinity {sorted(os.sched_getaffinity(0))}, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"ours = the default NMPC, make_controller('nmpc'): estimator "
          f"{base_cfg.estimator.value}, {base_cfg.sqp_iterations} SQP iteration(s), QP "
          f"{base_cfg.qp_solver.value}")
    acados_ok = False
    if args.acados:
        sys.path.insert(0, str(HERE))
        from acados_env import AcadosEnvError, ensure_env

        try:
            info = ensure_env()
            acados_ok = True
            print(f"acados: comma-deps-acados {info['acados']} in .bench-venv/acados, its "
                  f"vendored casadi moved aside, casadi {info['casadi']}, Cython "
                  f"{info['cython']}")
        except AcadosEnvError as exc:
            print(f"acados: skipped, its environment cannot be built here: {exc}")
    else:
        print("acados: not run (add --acados; it builds its own environment)")
    # warm-up (libraries loaded, caches and the interpreter's specialisation warm): the
    # first closed loop of a process is otherwise slower, whichever row it is
    closed_loop(NmpcController(model, dataclasses.replace(base_cfg, timeout_s=10.0)), model,
                min(steps, 200))
    rows = []
    ok = True
    profiles = {}
    goals = {}
    rounds: dict[int, list[dict[str, float]]] = {}
    for p in args.horizons:
        N = min(args.control_steps, p)
        cfg = dataclasses.replace(base_cfg, prediction_steps=p, control_steps=N,
                                  timeout_s=10.0)

        def variant(**kw: object) -> NmpcConfig:
            return dataclasses.replace(cfg, **kw)  # noqa: B023 -- used in this iteration
        # (name, controller, steps, same QPs as ours: compare the inputs exactly)
        solvers = [
            (OURS, NmpcController(model, cfg), steps, True),
            ("ours (numpy condensing)", NumpyCondensingController(model, cfg), steps, True),
            ("ours (recording)", NmpcController(model, cfg, record_prediction=True), steps,
             True),
            (PROPOSAL, NmpcController(model, cfg, estimator=make_estimator(
                model, cfg, DT, compiled=False)), steps, True),
            ("ours (casadi DAQP)", NmpcController(model, variant(
                qp_solver=QpSolver.CASADI_DAQP)), steps, True),
            ("ours (paper, open loop)", NmpcController(model, variant(
                estimator="open_loop")), steps, False),
            ("ours (EKF)", NmpcController(model, variant(estimator="ekf")), steps, False),
            ("ours (SQP)", NmpcController(model, variant(sqp_iterations=10,
                                                         sqp_tolerance=1e-6)), steps, False)]
        if not args.no_ipopt:
            solvers += [("ipopt (MS)", IpoptController(model, cfg), steps, False),
                        ("slsqp (SS, FD)", SlsqpController(model, cfg), args.slsqp_steps,
                         False)]
        res: dict[str, dict] = {}
        exact = {name for name, _, _, same in solvers if same}
        per_round: list[dict[str, float]] = []  # medians (ms) of each round

        for _ in range(args.rounds):
            per_round.append({})
            for name, ctl, n, _ in solvers:
                pool(res, per_round, name, closed_loop(ctl, model, n), n)
            if acados_ok:
                for variant_name, name in ACADOS_VARIANTS.items():
                    try:
                        r = run_acados(variant_name, cfg, steps)
                    except RuntimeError as exc:
                        print(f"acados {variant_name}, p = {p}: {exc}")
                        continue
                    pool(res, per_round, f"{name} ({r['wrapper']})", r, steps)
                    pool(res, per_round, f"{OURS} beside {variant_name}", r["ours"], steps)
                    exact.add(f"{OURS} beside {variant_name}")
                # ours once more after acados: the machine's load drifts between the runs
                pool(res, per_round, f"{OURS} again",
                     closed_loop(NmpcController(model, cfg), model, steps), steps)
                exact.add(f"{OURS} again")
        rounds[p] = per_round
        if args.profile:
            profiles[p] = profile(NmpcController(model, cfg), model, steps)
        base = res[OURS]
        base_median = stats(base["times"])[0]
        for name, r in res.items():
            n = r["n"]
            late = slice(n // 2, None) if n == steps else slice(None)
            rmse = float(np.sqrt(np.mean(r["errs"][late] ** 2)))
            ref_rmse = float(np.sqrt(np.mean(base["errs"][:n][late] ** 2)))
            du = float(np.max(np.abs(r["u"] - base["u"][:n])))
            agree = abs(rmse - ref_rmse) <= args.tolerance_deg
            if name in exact:  # the same QPs, solved exactly
                agree &= du <= args.tolerance_w
            elif name.startswith("acados"):  # the same QPs, interior point to its tolerance
                agree &= du <= args.tolerance_acados_w
            ok &= agree or name == OURS
            st, cpu = stats(r["times"]), stats(r["cpu"])
            rows.append((p, name, n, *st, st[0] / base_median, cpu[0], cpu[2], du, rmse,
                         ref_rmse, agree, r["fallbacks"]))
        goals[p] = {name: stats(r["times"]) for name, r in res.items()}
    print()
    print(f"{'p':>3} {'solver':<30} {'steps':>5} {'median':>7} {'p95':>7} {'p99':>7} "
          f"{'max':>7} {'ratio':>7} {'cpu':>7} {'cpu':>7} {'max du':>8} {'RMSE':>6} "
          f"{'ours':>6} {'same':>5} {'fb':>3}")
    print(f"{'':>3} {'':<30} {'':>5} {'ms':>7} {'ms':>7} {'ms':>7} {'ms':>7} "
          f"{'x ours':>7} {'median':>7} {'p99':>7} {'W':>8} {'deg':>6} {'deg':>6}")
    for r in rows:
        print(f"{r[0]:>3} {r[1]:<30} {r[2]:>5} {r[3]:>7.3f} {r[4]:>7.3f} {r[5]:>7.3f} "
              f"{r[6]:>7.3f} {r[7]:>7.2f} {r[8]:>7.3f} {r[9]:>7.3f} {r[10]:>8.1e} "
              f"{r[11]:>6.3f} {r[12]:>6.3f} {str(r[13]):>5} {r[14]:>3}")
    print()
    print("steps: per round; median..max: StepRecord.solve_time_s (wall clock, pooled over "
          "the rounds); cpu: the CPU time of the call (time.thread_time, without the time "
          "the thread was preempted by other processes)")
    print("RMSE: top-view tracking error over the second half of the loop (SLSQP: over its "
          f"{args.slsqp_steps} steps, 'ours' over the same steps); max du: largest "
          "difference of the inputs sent from ours (W); same: |RMSE - ours| <= "
          f"{args.tolerance_deg} deg, and max du <= {args.tolerance_w:g} W (the rows that "
          f"solve the same QPs exactly), <= {args.tolerance_acados_w:g} W (acados); fb: "
          "fallbacks; oob: acados out of the box.")
    for p, prof in profiles.items():
        print(f"profile, {OURS}, p = {p}: per-step medians in µs: "
              + ", ".join(f"{k} {v:.1f}" for k, v in prof.items()))
    for p, per_round in rounds.items():
        if len(per_round) > 1:
            print(f"rounds, p = {p}: medians (ms) of each round: " + "; ".join(
                ", ".join(f"{k} {v:.3f}" for k, v in r.items() if k.startswith(
                    (OURS, PROPOSAL, ACADOS_VARIANTS["tuned"]))) for r in per_round))
    for p, g in goals.items():
        med, _, p99, _ = g[OURS]
        print(f"goals, p = {p}, {OURS} ({base_cfg.estimator.value} estimator): median "
              f"{med:.3f} ms (<= {GOAL_MEDIAN_MS}: {verdict(med <= GOAL_MEDIAN_MS)}), p99 "
              f"{p99:.3f} ms (<= {GOAL_P99_MS:g}: {verdict(p99 <= GOAL_P99_MS)})")
        for variant_name, label in ACADOS_VARIANTS.items():
            row = [k for k in g if k.startswith(label)]
            if not row:
                continue
            beside = g[f"{OURS} beside {variant_name}"][0]
            ratio = g[row[0]][0] / beside
            print(f"  {row[0]} / ours, in lockstep in one process: {ratio:.2f}x "
                  + (f"(>= {GOAL_ACADOS_RATIO}: {verdict(ratio >= GOAL_ACADOS_RATIO)}) "
                     if variant_name == "tuned" else "")
                  + f"(median {g[row[0]][0]:.3f} against {beside:.3f} ms); against the "
                  f"separate runs of ours: {g[row[0]][0] / med:.2f}x, and "
                  f"{g[row[0]][0] / g[OURS + ' again'][0]:.2f}x after it")
        prop = g[PROPOSAL]
        print(f"  {PROPOSAL}: median {prop[0]:.3f} ms, p99 {prop[2]:.3f} ms, "
              f"{prop[0] / med:.2f}x the time of ours (the compiled update)")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    print("all solvers agree" if ok else "SOLVERS DISAGREE")


if __name__ == "__main__":
    main()
