"""Arm model: build and evaluation times, the TCA-count check, simplification and coupling.

Run::

    python benchmarks/arm_model.py                 # everything (about 3 minutes on 2 cores)
    python benchmarks/arm_model.py --only timing   # or: config, simplification, coupling

Compile times are measured cold, in a temporary cache. The numbers quoted in docs/arm.md
come from this script.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import tempfile
import time
from collections.abc import Callable

import numpy as np

from tcawrist.arm_params import ArmParams, load_arm
from tcawrist.model.arm import ArmIntegrator, ArmModel, _make_functions, symbolic_arm
from tcawrist.model.arm_decoupled import coupling_effect, probe_powers, trajectory_errors
from tcawrist.model.arm_lagrangian import Formulation, LinkModel, arm_param_vector
from tcawrist.model.compiled import compile_functions


def _best(fn: Callable[[], object], repeat: int = 5, number: int = 20) -> float:
    """Best mean time of ``number`` calls over ``repeat`` rounds (s)."""
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t) / number)
    return best


def _time_one(a: ArmParams, form: Formulation) -> str:
    """One table row: build, compile and evaluation times of an arm and formulation."""
    n = a.n_modules
    symbolic_arm.cache_clear()
    t0 = time.perf_counter()
    symbolic_arm(n, LinkModel.ROD, form)
    t1 = time.perf_counter()
    fns = _make_functions(n, LinkModel.ROD, form)
    t2 = time.perf_counter()
    p = np.asarray(arm_param_vector(a))
    x = np.concatenate([np.full(2 * n, 0.1), np.zeros(2 * n), np.full(3 * n, 25.0)])
    u = np.ones(3 * n)
    vm = _best(lambda: fns[0](x, u, p), number=5)
    t_c = compiled = rk4 = cv = st = "-"
    if form is Formulation.PROJECTED or n <= 2:
        with tempfile.TemporaryDirectory() as tmp:
            old = os.environ.get("TCAWRIST_CACHE")
            os.environ["TCAWRIST_CACHE"] = tmp
            try:
                tc = time.perf_counter()
                lib = compile_functions(f"bench_arm{n}_{form.value}", fns, flags=("-O1",))
                t_c = f"{time.perf_counter() - tc:.1f}"
            finally:
                if old is None:
                    del os.environ["TCAWRIST_CACHE"]
                else:
                    os.environ["TCAWRIST_CACHE"] = old
            ode_c = lib[fns[0].name()]
            compiled = f"{1e6 * _best(lambda: ode_c(x, u, p)):.1f}"
    if form is Formulation.PROJECTED:
        m = ArmModel(a, formulation=form)
        xr, u1 = m.rest_state(), np.ones((1, 3 * n))
        integ = ArmIntegrator(m, 0.1, "rk4")
        integ.run(xr, u1)
        t_rk4 = _best(lambda: integ.run(xr, u1), 3, 10)
        rk4 = f"{1e3 * t_rk4:.2f} ({1e6 * t_rk4 / (4 * integ.substeps):.1f})"
        ad = ArmIntegrator(m, 0.1, "adaptive")
        ad.run(xr, u1)
        cv = f"{1e3 * _best(lambda: ad.run(xr, u1), 2, 3):.1f}"
        T = m.ambient_C.copy()
        T[0::3] += 60
        st = f"{1e3 * _best(lambda: m.static_equilibrium(T), 3, 5):.2f}"
    return (f"| {n} | {form.value} | {t1 - t0:.2f} | {t2 - t1:.2f} | "
            f"{fns[0].n_instructions()} | {t_c} | {compiled} | {1e6 * vm:.0f} | {rk4} | "
            f"{cv} | {st} |")


def timing(max_modules: int) -> None:
    print("## Build and evaluation times (one core of the machine running this)")
    print("| N | formulation | symbolic build (s) | functions (s) | ODE instructions | "
          "compile to C (s) | ODE compiled (µs) | ODE interpreted (µs) | "
          "RK4 period 0.1 s, ms (per ODE, µs) | CVODES period (ms) | statics solve (ms) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    arm3 = load_arm("arm3")
    for n, form in itertools.product(range(1, max_modules + 1), Formulation):
        print(_time_one(arm3.with_modules((arm3.modules * 4)[:n]), form))
    print("ODE compiled / interpreted: one call from Python, CasADi's call overhead included; "
          "RK4: 40 substeps of the compiled ODE inside CasADi (per-ODE time in brackets); "
          "CVODES: Adams on the interpreted ODE; Lagrange with N = 3 is not compiled.")
    print()


def config() -> None:
    print("## TCA counts per side: gravity moment, holding heat, sag")
    print("Grid: every module at theta in {0, 10, 20, 30}°, phi in steps of 60° (6859 poses);"
          " holding heat = the least TCA temperature rise that holds the pose statically "
          "(limit T_max - T_amb = 125 K).")
    print("| mounting | counts (mount to tip) | gravity moment at uniform 20° (mN m) | "
          "heat at uniform 20° (K) | worst heat over the grid (K) | "
          "sag: mount module / tip (deg / mm) |")
    print("|---|---|---|---|---|---|")
    base = load_arm("arm3")
    poses = [(0.0, 0.0)] + [(math.radians(t), math.radians(p)) for t in (10, 20, 30)
                            for p in range(0, 360, 60)]
    grid = list(itertools.product(poses, repeat=3))
    for mount, counts in itertools.product(("hanging", "upright"),
                                           ((3, 2, 1), (1, 2, 3), (1, 1, 1))):
        m = ArmModel(base.with_mounting(mount).with_counts(counts))
        worst = np.zeros(3)
        for g in grid:
            q = m.rest_state([p[0] for p in g], [p[1] for p in g])[:6]
            worst = np.maximum(worst, (m.holding_temperatures(q) - 25).reshape(3, 3).max(1))
        q20 = m.rest_state(np.radians([20] * 3), np.radians([90] * 3))[:6]
        tau = 1e3 * m.gravity_torques(q20)
        uni = (m.holding_temperatures(q20) - 25).reshape(3, 3).max(1)
        # sag: modules 2 and 3 heated to hold 30° each; module 1 left at ambient
        q30 = m.rest_state(np.radians([0, 30, 30]), np.radians([90] * 3))[:6]
        T = m.holding_temperatures(q30)
        T[:3] = 25.0
        qs = m.static_equilibrium(T, q30)
        sag = math.degrees(m.module_poses(qs)[0, 0])
        dtip = 1e3 * np.linalg.norm(m.tip_position(qs) - m.tip_position(q30))
        f = ", ".join
        print(f"| {mount} | {counts} | {f(f'{v:.1f}' for v in tau)} | "
              f"{f(f'{v:.1f}' for v in uni)} | {f(f'{v:.1f}' for v in worst)} | "
              f"{sag:.2f} / {dtip:.1f} |")
    print()


def _static_poses(m: ArmModel) -> list[np.ndarray]:
    out = []
    for dT in (30.0, 60.0, 90.0):
        for i, j in itertools.product(range(m.n), range(3)):
            T = m.ambient_C.copy()
            T[3 * i + j] += dT
            out.append(T)
    return out


def simplification(arm: ArmParams) -> None:
    print(f"## Simplification: lumped links against rods ({arm.name}, {arm.mounting.value})")
    rod, lumped = ArmModel(arm), ArmModel(arm, links="lumped")
    Ts = _static_poses(rod)
    qa = np.array([rod.static_equilibrium(T) for T in Ts])
    qb = np.array([lumped.static_equilibrium(T) for T in Ts])
    st = trajectory_errors(rod, qa, qb)
    U = probe_powers(arm.n_modules, 120.0, 0.1, 1.48)
    for i, mod in enumerate(arm.modules):
        U[:, 3 * i:3 * i + 3] *= mod.count_per_side
    x0 = rod.rest_state()
    Xa = ArmIntegrator(rod, 0.1, "rk4").run(x0, U)
    Xb = ArmIntegrator(lumped, 0.1, "rk4").run(x0, U)
    dy = trajectory_errors(rod, Xa, Xb)
    x = rod.rest_state(np.radians([15] * 3), np.radians([0, 120, 240]))
    Ma, Mb = rod.mass_matrix(x[:6]), lumped.mass_matrix(x[:6])
    u = np.ones(9)
    ta = _best(lambda: rod.dynamics(x, u))
    tb = _best(lambda: lumped.dynamics(x, u))
    print(f"static ({len(Ts)} poses): theta max error per module "
          f"{np.round(st['theta_max_deg'], 4).tolist()} deg, tip max {st['tip_max_mm']:.3f} mm")
    print(f"dynamic (120 s probe): theta RMSE {np.round(dy['theta_rmse_deg'], 4).tolist()} deg, "
          f"tip RMSE {dy['tip_rmse_mm']:.3f} mm, max {dy['tip_max_mm']:.3f} mm "
          f"(tip travel {dy['tip_travel_mm']:.0f} mm)")
    print(f"mass matrix at 15°: relative Frobenius difference "
          f"{np.linalg.norm(Ma - Mb) / np.linalg.norm(Ma):.3f}")
    print(f"ODE call from Python: rod {1e6 * ta:.1f} µs, lumped {1e6 * tb:.1f} µs")
    print()


def coupling(arm: ArmParams) -> None:
    print(f"## Coupling: decoupled per-module model against the coupled one ({arm.name}, "
          f"{arm.mounting.value}, tip payload {1e3 * arm.payload_kg:.0f} g)")
    t = time.perf_counter()
    r = coupling_effect(arm)
    s, d = r.static, r.dynamic
    print(f"static ({s['poses']} poses): theta max error per module "
          f"{np.round(s['theta_max_deg'], 3).tolist()} deg; tip RMSE {s['tip_rmse_mm']:.2f} mm,"
          f" max {s['tip_max_mm']:.2f} mm")
    print(f"dynamic (120 s, three sines per module): theta RMSE "
          f"{np.round(d['theta_rmse_deg'], 3).tolist()} deg, theta max "
          f"{np.round(d['theta_max_deg'], 3).tolist()} deg, phi max "
          f"{np.round(d['phi_max_deg'], 2).tolist()} deg; tip RMSE {d['tip_rmse_mm']:.2f} mm, "
          f"max {d['tip_max_mm']:.2f} mm (tip travel {d['tip_travel_mm']:.0f} mm) "
          f"[{time.perf_counter() - t:.1f} s]")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["timing", "config", "simplification", "coupling"])
    ap.add_argument("--max-modules", type=int, default=3)
    args = ap.parse_args()
    arms = [load_arm("arm3"), load_arm("arm3_upright")]
    if args.only in (None, "timing"):
        timing(args.max_modules)
    if args.only in (None, "config"):
        config()
    if args.only in (None, "simplification"):
        for a in arms:
            simplification(a)
    if args.only in (None, "coupling"):
        for a in arms:
            coupling(a)
            coupling(a.with_payload(0.05))


if __name__ == "__main__":
    main()
