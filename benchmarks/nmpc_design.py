"""Closed-loop evidence for the NMPC's design choices (the numbers of docs/nmpc.md).

Prints four tables:

1. prediction grid and horizon (step, p, N) on the nominal model;
2. weight units (Q on degrees or radians);
3. the quasi-static model's error against the full model, and the RK4 stability of the
   full mechanics at the grid steps;
4. temperature estimators under model error (plant ``twin`` or wind x1.3, model ``paper``).

The reference is a 2.5 deg circle with a 60 s period (reachable by the ``paper`` set
below T_max: see docs/nmpc.md); errors are over the second period of a 120 s run.

Usage::

    python benchmarks/nmpc_design.py
"""

from __future__ import annotations

import math

import numpy as np

from tcawrist import params
from tcawrist.control.base import Reference
from tcawrist.control.nmpc import NmpcConfig, NmpcController
from tcawrist.control.nmpc_model import static_function
from tcawrist.model import WristModel
from tcawrist.sim import ImuModel, SimulatedPlant

DT = 0.1


def reference(t: float) -> tuple[float, float]:
    """2.5 deg circle, 60 s period."""
    return math.radians(2.5), (2 * math.pi * t / 60.0) % (2 * math.pi)


def closed_loop(controller: NmpcController, plant_model: WristModel, duration: float = 120.0,
                imu: ImuModel | None = None) -> dict:
    """One run; returns the logged arrays."""
    plant = SimulatedPlant(plant_model, dt=DT, method="rk4", imu=imu, seed=1)
    meas = plant.reset()
    controller.reset()
    log: dict[str, list] = {k: [] for k in ("t", "x", "r", "u", "T_est", "solve")}
    for i in range(round(duration / DT)):
        t = i * DT
        pv = np.array([reference(t + s) for s in controller.preview_times])
        rec = controller(t, meas, Reference(*reference(t), preview=pv))
        log["t"].append(t)
        log["x"].append(plant.state)
        log["r"].append(reference(t))
        log["u"].append(rec.u)
        log["T_est"].append(rec.extra["temperatures_C"])
        log["solve"].append(rec.solve_time_s)
        meas = plant.step(rec.u)
    return {k: np.asarray(v) for k, v in log.items()}


def metrics(log: dict, after: float = 60.0) -> dict[str, float]:
    """Tracking errors (deg) after ``after`` s, temperatures and powers."""
    s = log["t"] >= after
    x, r = log["x"][s], log["r"][s]
    zt = x[:, :1] * np.c_[np.cos(x[:, 1]), np.sin(x[:, 1])]
    zr = r[:, :1] * np.c_[np.cos(r[:, 1]), np.sin(r[:, 1])]
    dphi = np.angle(np.exp(1j * (x[:, 1] - r[:, 1])))
    Te = log["T_est"][s] - x[:, 4:]
    return {
        "theta_rmse": math.degrees(float(np.sqrt(np.mean((x[:, 0] - r[:, 0]) ** 2)))),
        "theta_me": math.degrees(float(np.max(np.abs(x[:, 0] - r[:, 0])))),
        "phi_rmse": math.degrees(float(np.sqrt(np.mean(dphi**2)))),
        "top_rmse": math.degrees(float(np.sqrt(np.mean(np.sum((zt - zr) ** 2, axis=1))))),
        "T_max": float(log["x"][:, 4:].max()),
        "P_mean": float(log["u"][s].sum(axis=1).mean()),
        "T_err": float(np.sqrt(np.mean(Te**2))),
        "solve_ms": 1e3 * float(np.median(log["solve"])),
    }


def row(name: str, m: dict[str, float]) -> str:
    return (f"{name:<34} {m['theta_rmse']:>7.3f} {m['theta_me']:>7.3f} {m['phi_rmse']:>7.2f} "
            f"{m['top_rmse']:>7.3f} {m['T_max']:>7.1f} {m['P_mean']:>7.2f} {m['T_err']:>7.2f} "
            f"{m['solve_ms']:>7.3f}")


HEADER = (f"{'':<34} {'th RMSE':>7} {'th ME':>7} {'ph RMSE':>7} {'top':>7} {'T max':>7} "
          f"{'sum P':>7} {'T err':>7} {'solve':>7}\n"
          f"{'':<34} {'deg':>7} {'deg':>7} {'deg':>7} {'deg':>7} {'C':>7} {'W':>7} "
          f"{'K':>7} {'ms':>7}")


def main() -> None:
    paper = WristModel(params.load("paper"))
    print("1. grid and horizon (plant = model = paper)")
    print(HEADER)
    for name, cfg in [
        ("h 0.1 s, p 20, N 20 (2 s)", NmpcConfig(step_s=0.1, prediction_steps=20,
                                                 control_steps=20)),
        ("h 0.1 s, p 20, N 10 (2 s)", NmpcConfig(step_s=0.1, prediction_steps=20)),
        ("h 0.5 s, p 60, N 10 (30 s)", NmpcConfig(step_s=0.5, prediction_steps=60)),
        ("h 1 s, p 10, N 10 (10 s)", NmpcConfig(prediction_steps=10)),
        ("h 1 s, p 20, N 10 (20 s)", NmpcConfig(prediction_steps=20)),
        ("h 1 s, p 30, N 10 (30 s) default", NmpcConfig()),
        ("h 1 s, p 40, N 10 (40 s)", NmpcConfig(prediction_steps=40)),
        ("h 1 s, p 30, N 5", NmpcConfig(control_steps=5)),
        ("h 1 s, p 30, N 20", NmpcConfig(control_steps=20)),
        ("h 1 s, p 30, N 10, SQP x10", NmpcConfig(sqp_iterations=10, sqp_tolerance=1e-6)),
    ]:
        print(row(name, metrics(closed_loop(NmpcController(paper, cfg), paper))))

    print("\n2. weight units (Q = 25, R = 2, S = 0.25 throughout)")
    print(HEADER)
    for name, cfg in [
        ("Q on deg, h 1 s, p 30 (default)", NmpcConfig()),
        ("Q on rad, h 1 s, p 30", NmpcConfig(angle_unit="rad")),
        ("Q on rad, h 0.1 s, p 20 (2 s)", NmpcConfig(angle_unit="rad", step_s=0.1,
                                                     prediction_steps=20)),
        ("Q on deg, S = 0", NmpcConfig(s_weight=(0.0, 0.0, 0.0))),
    ]:
        print(row(name, metrics(closed_loop(NmpcController(paper, cfg), paper))))

    print("\n3. quasi-static model vs full model (plant: RK4, 20 substeps per 0.1 s)")
    f = static_function(1)
    log = closed_loop(NmpcController(paper), paper)
    z = np.array([np.asarray(f(x[4:], paper.p)[1]).ravel() for x in log["x"]])
    zt = log["x"][:, :1] * np.c_[np.cos(log["x"][:, 1]), np.sin(log["x"][:, 1])]
    e = np.degrees(np.linalg.norm(z - zt, axis=1))
    print(f"   along the NMPC closed loop: pose - static pose of the true temperatures: "
          f"RMS {np.sqrt(np.mean(e**2)):.4f} deg, max {e.max():.4f} deg")
    plant = SimulatedPlant(paper, dt=DT, method="rk4")
    plant.reset()
    rng = np.random.default_rng(0)
    e2 = []
    for i in range(600):
        if i % 10 == 0:
            u = rng.uniform(0.0, 3.0, 3)
        plant.step(u)
        x = plant.state
        zs = np.asarray(f(x[4:], paper.p)[1]).ravel()
        e2.append(math.degrees(np.linalg.norm(zs - x[0] * np.array([math.cos(x[1]),
                                                                     math.sin(x[1])]))))
    e2 = np.array(e2)
    print(f"   random 0-3 W steps every 1 s: RMS {np.sqrt(np.mean(e2**2)):.4f} deg, "
          f"max {e2.max():.4f} deg")
    # RK4 on the full mechanics: eigenvalues of the linearised model at rest
    x0 = paper.to_internal(paper.rest_state())
    eps = 1e-7
    A = np.column_stack([(paper.dynamics_internal(x0 + eps * np.eye(7)[i], np.zeros(3))
                          - paper.dynamics_internal(x0 - eps * np.eye(7)[i], np.zeros(3)))
                         / (2 * eps) for i in range(7)])
    lam = np.linalg.eigvals(A)
    mech = lam[np.argmax(np.abs(lam))]
    print(f"   fastest eigenvalue {mech:.2f} 1/s ({abs(mech.imag) / 2 / math.pi:.2f} Hz, "
          f"zeta {-mech.real / abs(mech):.3f}); slowest {lam[np.argmin(np.abs(lam))]:.4f} 1/s")
    for h in (0.005, 0.05, 0.1, 1.0):
        zh = mech * h
        R = 1 + zh + zh**2 / 2 + zh**3 / 6 + zh**4 / 24
        print(f"   one RK4 step of h = {h:>5g} s: |R(lambda h)| = {abs(R):.4g} "
              f"({'stable' if abs(R) < 1 else 'UNSTABLE'})")

    print("\n4. temperature estimators under model error (model = paper)")
    print(HEADER)
    wind = WristModel(params.load("paper").replace(environment={"wind_factor": 1.3}))
    twin = WristModel(params.load("twin"))
    for pname, pm, imu in [("wind x1.3", wind, None), ("twin", twin, None),
                           ("twin, IMU noise 0.05 deg", twin, ImuModel(noise_deg=0.05))]:
        for est in ("open_loop", "ekf"):
            cfg = NmpcConfig(estimator=est)
            print(row(f"{pname}: {est}", metrics(closed_loop(NmpcController(paper, cfg), pm,
                                                             imu=imu))))
        cfg = NmpcConfig(output_bias_time_s=0.0)
        print(row(f"{pname}: open_loop, no output bias",
                  metrics(closed_loop(NmpcController(paper, cfg), pm, imu=imu))))


if __name__ == "__main__":
    main()
