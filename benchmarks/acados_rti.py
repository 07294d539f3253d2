"""acados SQP-RTI on the NMPC's OCP, in the closed loop of ``nmpc_speed.py``.

Runs inside the separate environment of ``acados_env.py`` (never in the project's: acados'
wheel replaces casadi); ``nmpc_speed.py --acados`` starts it as a subprocess and compares
its inputs and times with ours. The OCP is the one of :mod:`tcawrist.control.nmpc_ocp`:

* state ``x = (T, u_prev)`` (temperatures and the last move, for the ``R`` term and the
  held tail), input ``u``, 10 shooting stages of 1 s (one per move: move blocking), the
  exact thermal discretisation as an explicit discrete model;
* cost ``NONLINEAR_LS`` (Gauss-Newton): at stage 0 ``S u`` and ``R (u - u_prev)``; at
  stages 1..N-1 also ``w z(T_k)`` against ``w (r_k - d)``; the held tail (stages N..p,
  input ``u_{N-1}`` held) folded into the terminal cost as the explicit temperatures
  ``T_{N+j}(x_N)``, their top views and ``(p - N) S`` on ``u_{N-1}``; weights doubled
  (acados prices ``1/2 ||y - yref||^2_W``);
* ``z(T)`` the project's quasi-static map (``static_symbolic``) as an explicit function
  whose derivative is the project's implicit-function Jacobian (CasADi
  ``custom_jacobian``), not AD through the Newton iterations;
* bounds ``0 <= u <= P_max``, ``T_k <= max(T_max, T_free_k)`` at stages 1..N-1 and as
  terminal linear constraints over the tail (the QP's ``G U <= max(T_max - T_free, 0)``);
* each step the state guess is set to the temperatures of the warm-start moves (as our
  condensed RTI linearises), so both solve the same QP.

Variants: ``tuned`` (HPIPM ``SPEED_ABS``, Cython wrapper, the moves guess left in place:
it is acados' previous solution, as ours) and ``default`` (acados out of the box: ctypes
wrapper, HPIPM ``BALANCE``, every guess set). Usage (inside the acados environment)::

    python benchmarks/acados_rti.py --variant tuned --out result.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT / "benchmarks")]

import acados  # noqa: E402  (after the environment set-up below)

LIB = acados.LIB_DIR
if LIB not in os.environ.get("LD_LIBRARY_PATH", "").split(":"):  # dlopen needs it at start
    env = dict(os.environ, LD_LIBRARY_PATH=LIB + ":" + os.environ.get("LD_LIBRARY_PATH", ""),
               PATH=str(Path(sys.executable).parent) + ":" + os.environ.get("PATH", ""))
    os.execve(sys.executable, [sys.executable, *sys.argv], env)  # (PATH: the env's cython)
os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)

import casadi as ca  # noqa: E402
from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver  # noqa: E402

from tcawrist import params  # noqa: E402
from tcawrist.control.nmpc import NmpcConfig, NmpcController, OcpSolution  # noqa: E402
from tcawrist.control.nmpc_model import static_symbolic  # noqa: E402
from tcawrist.model import WristModel  # noqa: E402

VARIANTS = ("tuned", "default")
#: lower temperature bound (°C), never active (a TCA cannot cool below ambient): HPIPM
#: needs finite lower bounds here; with -1e9 its interior point hits 50 iterations a step
T_LOW_C = 0.0


def top_view_function(model: WristModel) -> ca.Function:
    """``z(T)`` with the project's Jacobian ``dz/dT`` as its derivative."""
    f = static_symbolic()
    T = ca.SX.sym("T", 3)
    _, z, dz = f(T, ca.DM(model.p))
    jac = ca.Function("jac_tcawrist_z", [T, ca.SX.sym("z", 2)], [dz])
    return ca.Function("tcawrist_z", [T], [z],
                       {"custom_jacobian": jac, "jac_penalty": 0, "never_inline": True})


class AcadosController(NmpcController):
    """Same controller (estimator, disturbance, fallbacks); the OCP solved by acados."""

    def __init__(self, model: WristModel, config: NmpcConfig, dt: float, variant: str,
                 build_dir: Path, qp_solver: str = "PARTIAL_CONDENSING_HPIPM") -> None:
        super().__init__(model, config, dt)
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}")
        self.variant = variant
        o = self.ocp
        p, N = o.p, o.N
        th = o.thermal
        a, b, Ta = ca.DM(th.a), ca.DM(th.b), th.ambient
        cfg = self.config
        w = ca.DM(o.w)
        zf = top_view_function(model)

        x, u = ca.MX.sym("x", 6), ca.MX.sym("u", 3)
        T, up = x[:3], x[3:]
        am = AcadosModel()
        qp_tag = "".join(w[0] for w in qp_solver.lower().split("_"))
        am.name = f"tcawrist_rti_{variant}_{qp_tag}_p{p}_n{N}"
        am.x, am.u = x, u
        am.disc_dyn_expr = ca.vertcat(Ta + a * (T - Ta) + b * u, u)
        am.cost_y_expr_0 = ca.vertcat(u, u - up)
        am.cost_y_expr = ca.vertcat(w * zf(T), u, u - up)
        tail = []
        for j in range(p - N + 1):  # stages N..p: T_{N+j} from x_N = (T_N, u_{N-1})
            aj = np.asarray(th.a) ** j
            Tj = Ta + ca.DM(aj) * (T - Ta) + ca.DM(np.asarray(th.b) * (1 - aj)
                                                   / (1 - np.asarray(th.a))) * up
            tail.append(Tj)
        am.cost_y_expr_e = ca.vertcat(*[w * zf(Tj) for Tj in tail], up)

        ocp = AcadosOcp()
        ocp.model = am
        ocp.dims.N = N
        ocp.solver_options.tf = float(N * cfg.step_s)
        S, R = np.asarray(cfg.s_weight, float), np.asarray(cfg.r_weight, float)
        ocp.cost.cost_type_0 = ocp.cost.cost_type = ocp.cost.cost_type_e = "NONLINEAR_LS"
        ocp.cost.W_0 = 2 * np.diag(np.r_[S, R])
        ocp.cost.W = 2 * np.diag(np.r_[1.0, 1.0, S, R])
        ocp.cost.W_e = 2 * np.diag(np.r_[np.ones(2 * len(tail)), (p - N) * S])
        ocp.cost.yref_0 = np.zeros(6)
        ocp.cost.yref = np.zeros(8)
        ocp.cost.yref_e = np.zeros(2 * len(tail) + 3)
        pmax = float(o.max_power)
        ocp.constraints.idxbu = np.arange(3)
        ocp.constraints.lbu, ocp.constraints.ubu = np.zeros(3), np.full(3, pmax)
        ocp.constraints.x0 = np.r_[np.full(3, Ta), np.zeros(3)]
        ocp.constraints.idxbx = np.arange(3)
        ocp.constraints.lbx = np.full(3, T_LOW_C)
        ocp.constraints.ubx = np.full(3, o.max_temperature)
        Ce = np.zeros((3 * len(tail), 6))
        for j in range(len(tail)):
            aj = np.asarray(th.a) ** j
            Ce[3 * j:3 * j + 3, :3] = np.diag(aj)
            Ce[3 * j:3 * j + 3, 3:] = np.diag(np.asarray(th.b) * (1 - aj) / (1 - th.a))
        # constant part of T_{N+j}: T_amb (1 - a^j)
        self._Ce_off = Ta * (1 - np.asarray(th.a)[None, :] ** np.arange(len(tail))[:, None]
                             ).ravel()
        ocp.constraints.C_e = Ce
        ocp.constraints.lg_e = np.full(Ce.shape[0], T_LOW_C) - self._Ce_off
        ocp.constraints.ug_e = np.full(Ce.shape[0], o.max_temperature) - self._Ce_off
        so = ocp.solver_options
        so.integrator_type = "DISCRETE"
        so.nlp_solver_type = "SQP_RTI"
        so.hessian_approx = "GAUSS_NEWTON"
        so.qp_solver = qp_solver
        so.print_level = 0
        if variant == "tuned":
            so.hpipm_mode = "SPEED_ABS"
        build_dir.mkdir(parents=True, exist_ok=True)
        ocp.code_export_directory = str(build_dir / f"c_{am.name}")
        json_file = str(build_dir / f"{am.name}.json")
        cwd = os.getcwd()
        os.chdir(build_dir)
        try:
            if variant == "tuned":
                AcadosOcpSolver.generate(ocp, json_file=json_file)
                AcadosOcpSolver.build(ocp.code_export_directory, with_cython=True,
                                      verbose=False)
                if not list(Path(ocp.code_export_directory).glob("acados_ocp_solver_pyx*.so")):
                    raise RuntimeError("acados: the Cython wrapper did not build (run `make "
                                       f"ocp_cython` in {ocp.code_export_directory})")
                sys.path.insert(0, str(build_dir))  # the wrapper is imported by its path
                self.solver = AcadosOcpSolver.create_cython_solver(json_file)
                self.wrapper = "cython"
            else:
                self.solver = AcadosOcpSolver(ocp, json_file=json_file, verbose=False)
                self.wrapper = "ctypes"
        finally:
            os.chdir(cwd)
        self._w = np.asarray(o.w)
        self._zeros6 = np.zeros(6)
        self._ntail = len(tail)
        self._top_view = np.zeros((p, 2))

    def solve_ocp(self, T, U, ref, u_prev, bias, start) -> OcpSolution:  # noqa: D102
        o, s = self.ocp, self.solver
        N = o.N
        x0 = np.concatenate([T, u_prev])
        s.constraints_set(0, "lbx", x0)
        s.constraints_set(0, "ubx", x0)
        Tp = o.temperatures(T, U)  # the linearisation point of our condensed RTI
        ubT = np.maximum(o.max_temperature, o.free_response(T))
        wr = self._w * (ref - bias)
        set_u = self.variant != "tuned"
        for k in range(N):
            if set_u:
                s.set(k, "u", U[k])
            s.set(k + 1, "x", np.concatenate([Tp[k], U[k]]))
        for k in range(1, N):
            s.set(k, "yref", np.concatenate([wr[k - 1], self._zeros6]))
            s.constraints_set(k, "ubx", ubT[k - 1])
        s.set(N, "yref", np.concatenate([wr[N - 1:].ravel(), np.zeros(3)]))
        s.constraints_set(N, "ug", ubT[N - 1:].ravel() - self._Ce_off)
        status = s.solve()
        if status != 0:
            raise RuntimeError(f"acados status {status}")
        Um = np.array([s.get(k, "u") for k in range(N)])
        return OcpSolution(moves=Um, top_view=self._top_view, iterations=0,
                           sqp_iterations=1, cost=math.nan)


def main() -> None:
    from nmpc_speed import DT, closed_loop  # the benchmark's loop and reference

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", choices=VARIANTS, default="tuned")
    ap.add_argument("--horizon", type=int, default=30)
    ap.add_argument("--control-steps", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--build-dir", type=Path,
                    default=ROOT / ".bench-venv" / "acados" / "build")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    model = WristModel(params.load("paper"))
    p = args.horizon
    cfg = NmpcConfig(prediction_steps=p, control_steps=min(args.control_steps, p),
                     timeout_s=10.0)
    t0 = time.perf_counter()
    ctl = AcadosController(model, cfg, DT, args.variant, args.build_dir)
    build_s = time.perf_counter() - t0
    r = closed_loop(ctl, model, round(args.duration / DT))
    import acados.acados_template as at

    args.out.write_text(json.dumps({
        "variant": args.variant, "wrapper": ctl.wrapper, "build_s": build_s,
        "hpipm_mode": "SPEED_ABS" if args.variant == "tuned" else "BALANCE",
        "acados_template": at.__file__, "casadi": ca.__version__,
        "times": r["times"].tolist(), "errs": r["errs"].tolist(), "u": r["u"].tolist(),
        "fallbacks": r["fallbacks"]}))


if __name__ == "__main__":
    main()
