"""Benchmark: steps per second of ``tcawrist/Wrist-v0`` and ``tcawrist/Arm-v0`` (a step = 0.1 s).

Measured, each over ``--steps`` steps with a fixed random policy (episodes reset as they
end, resets included):

* the plant alone (``SimulatedPlant.apply`` + ``advance`` + ``state``: the floor the
  environment sits on; it follows every speed-up of the integrator);
* one environment, unwrapped and through ``gymnasium.make`` (order and passive checks),
  with the thermal guard on (default) and off;
* ``gymnasium.make_vec`` ``sync`` (all sub-environments in this process: one core) and
  ``async`` (one process per sub-environment, as many as cores): total steps/s and
  steps/s per core used.

* ``tcawrist/Arm-v0`` (arm3, 9 channels, RK4 with 40 substeps): its plant alone, one
  environment with the guard on and off, and ``make_vec`` ``sync``, over ``--arm-steps``
  steps (the arm's period costs about 1.5-2 ms, so a few hundred steps/s).

Run: ``python benchmarks/gym_speed.py`` (``--steps 5000`` for a quick look, ``--envs 4``,
``--only arm`` or ``--only wrist``).
Every process runs one BLAS thread. The target of issue 15 is 5 000 steps/s per core.
"""

from __future__ import annotations

import argparse
import os
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402


def _policy(n: int, width: int | None = None, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (n, 3) if width is None else (n, width, 3)
    return rng.random(shape).astype(np.float32)


def bench_plant(steps: int) -> float:
    """Steps/s of the plant of a default episode alone."""
    from tcawrist.gym import WristEnv

    env = WristEnv()
    env.reset(seed=0)
    plant = env.plant
    U = _policy(steps) * plant.spec.max_power_W
    t0 = time.perf_counter()
    for u in U:
        plant.apply(u)
        plant.advance()
        _ = plant.state
    return steps / (time.perf_counter() - t0)


def bench_single(steps: int, make: bool, guard: bool) -> float:
    """Steps/s of one environment (resets included)."""
    import gymnasium as gym

    from tcawrist.gym import ENV_ID, WristEnv

    env = gym.make(ENV_ID, safety_guard=guard) if make else WristEnv(safety_guard=guard)
    env.reset(seed=0)
    A = _policy(steps)
    t0 = time.perf_counter()
    for a in A:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def bench_vector(steps: int, n_envs: int, mode: str) -> float:
    """Total steps/s of ``n_envs`` sub-environments (autoreset of Gymnasium's vector envs)."""
    import gymnasium as gym

    from tcawrist.gym import ENV_ID

    vec = gym.make_vec(ENV_ID, num_envs=n_envs, vectorization_mode=mode)
    try:
        vec.reset(seed=list(range(n_envs)))
        batches = max(steps // n_envs, 1)
        A = _policy(batches, n_envs)
        vec.step(A[0])  # the async workers' first step includes their start-up
        t0 = time.perf_counter()
        for a in A:
            vec.step(a)
        return batches * n_envs / (time.perf_counter() - t0)
    finally:
        vec.close()


def bench_arm_plant(steps: int) -> float:
    """Steps/s of the arm plant of a default ``Arm-v0`` episode alone."""
    from tcawrist.gym import ArmEnv

    env = ArmEnv()
    env.reset(seed=0)
    plant = env.plant
    U = _policy(steps, plant.spec.n_channels // 3) * plant.spec.max_power_W.reshape(-1, 3)
    t0 = time.perf_counter()
    for u in U:
        plant.apply(u.ravel())
        plant.advance()
        _ = plant.state
    return steps / (time.perf_counter() - t0)


def bench_arm_single(steps: int, guard: bool) -> float:
    """Steps/s of one ``Arm-v0`` environment (resets included)."""
    from tcawrist.gym import ArmEnv

    env = ArmEnv(safety_guard=guard)
    env.reset(seed=0)
    A = _policy(steps, env.n_modules).reshape(steps, -1)
    t0 = time.perf_counter()
    for a in A:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def bench_arm_vector(steps: int, n_envs: int) -> float:
    """Total steps/s of ``n_envs`` ``Arm-v0`` sub-environments, ``make_vec`` sync."""
    import gymnasium as gym

    from tcawrist.gym import ARM_ENV_ID

    vec = gym.make_vec(ARM_ENV_ID, num_envs=n_envs, vectorization_mode="sync")
    try:
        vec.reset(seed=list(range(n_envs)))
        batches = max(steps // n_envs, 1)
        A = _policy(batches * n_envs, vec.single_action_space.shape[0] // 3)
        A = A.reshape(batches, n_envs, -1)
        t0 = time.perf_counter()
        for a in A:
            vec.step(a)
        return batches * n_envs / (time.perf_counter() - t0)
    finally:
        vec.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per measurement")
    ap.add_argument("--envs", type=int, default=4, help="sub-environments of make_vec")
    ap.add_argument("--arm-steps", type=int, default=3000, help="steps per Arm-v0 measurement")
    ap.add_argument("--only", choices=("wrist", "arm"), default=None,
                    help="measure one environment only")
    args = ap.parse_args()
    import tcawrist.gym  # noqa: F401  (registers the id)

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    t_start = time.perf_counter()
    rows: list[tuple[str, float, int]] = []
    if args.only != "arm":
        bench_single(200, make=False, guard=True)  # compile / load the model once
        rows.append(("plant alone (apply + advance + state)", bench_plant(args.steps), 1))
        rows.append(("WristEnv, guard on", bench_single(args.steps, False, True), 1))
        rows.append(("WristEnv, guard off", bench_single(args.steps, False, False), 1))
        rows.append(("gymnasium.make, guard on", bench_single(args.steps, True, True), 1))
        rows.append((f"make_vec sync x{args.envs}",
                     bench_vector(args.steps, args.envs, "sync"), 1))
        used = min(args.envs, cores or 1)  # one process per core: more only time-share
        rows.append((f"make_vec async x{used}", bench_vector(args.steps, used, "async"),
                     used))
    if args.only != "wrist":
        bench_arm_single(50, guard=True)  # build the arm's functions once
        n = args.arm_steps
        rows.append(("Arm-v0: arm plant alone", bench_arm_plant(n), 1))
        rows.append(("Arm-v0: ArmEnv, guard on", bench_arm_single(n, True), 1))
        rows.append(("Arm-v0: ArmEnv, guard off", bench_arm_single(n, False), 1))
        rows.append((f"Arm-v0: make_vec sync x{args.envs}", bench_arm_vector(n, args.envs),
                     1))
    print(f"tcawrist/Wrist-v0 ({args.steps} steps each) and tcawrist/Arm-v0 "
          f"({args.arm_steps} steps each); a step = 0.1 s of plant time; {cores} cores "
          f"available")
    print(f"{'what':<40} {'steps/s':>9} {'cores':>6} {'steps/s/core':>13} {'us/step':>8}")
    for name, rate, n_cores in rows:
        print(f"{name:<40} {rate:9.0f} {n_cores:6d} {rate / n_cores:13.0f} "
              f"{1e6 * n_cores / rate:8.1f}")
    print(f"(benchmark wall time {time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
