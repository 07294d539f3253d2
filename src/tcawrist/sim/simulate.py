"""Open-loop simulation: `simulate(model_or_plant, inputs, duration)`."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from tcawrist.model.wrist import WristModel
from tcawrist.sim.integrators import IntervalIntegrator, Method
from tcawrist.sim.plant import SimulatedPlant
from tcawrist.sim.result import SimResult

__all__ = ["simulate", "sample_inputs"]

Inputs = Callable[[float], Any] | np.ndarray


def sample_inputs(inputs: Inputs, n: int, dt: float, n_fans: int = 0) -> np.ndarray:
    """Inputs for ``n`` periods as an (n, 3 + n_fans) array, from a callable or an array.

    The first three columns are powers (W); with ``n_fans`` the fan duties (0..1) follow.
    Without fan columns (3 values per period) the fans stay off.
    """
    width = 3 + n_fans
    shape = f"(n, 3) or (n, {width})" if n_fans else "(n, 3)"
    if callable(inputs):
        rows = []
        for k in range(n):
            r = np.asarray(inputs(k * dt), dtype=float).ravel()
            if r.size not in (3, width):
                fans = f" (then {n_fans} fan duties)" if n_fans else ""
                raise ValueError(f"inputs(t) must return 3 powers{fans}, got {r.size} values "
                                 f"at t = {k * dt:g} s")
            rows.append(r if r.size == width else np.concatenate([r, np.zeros(n_fans)]))
        U = np.array(rows).reshape(n, width)
    else:
        U = np.asarray(inputs, dtype=float)
        if U.ndim != 2 or U.shape[1] not in (3, width):
            raise ValueError(f"inputs must be a callable t -> u or an {shape} array, "
                             f"got shape {U.shape}")
        if U.shape[0] < n:
            raise ValueError(f"inputs has {U.shape[0]} rows, the run needs {n} (one per period)")
        U = U[:n]
        if U.shape[1] != width:
            U = np.column_stack([U, np.zeros((n, n_fans))])
    if not np.all(np.isfinite(U)):
        raise ValueError("inputs contain NaN or inf")
    if np.any(U[:, :3] < 0):
        raise ValueError("inputs must be powers >= 0 W (a TCA can only be heated)")
    if n_fans and np.any((U[:, 3:] < 0) | (U[:, 3:] > 1)):
        raise ValueError("fan duties must be in [0, 1]")
    return U


def _chunks(n: int, size: int) -> Iterator[tuple[int, int]]:
    for a in range(0, n, size):
        yield a, min(n, a + size)


def simulate(model_or_plant: WristModel | SimulatedPlant, inputs: Inputs, duration: float,
             x0: np.ndarray | None = None, dt: float = 0.1, method: Method | str | None = None,
             on_progress: Callable[[float, float], None] | None = None) -> SimResult:
    """Simulate the wrist open loop with zero-order-hold inputs.

    Parameters
    ----------
    model_or_plant
        A :class:`~tcawrist.model.WristModel` (integrated with the adaptive method unless
        ``method`` says otherwise) or a :class:`SimulatedPlant` (its integrator is used).
    inputs
        A callable ``t -> [P1, P2, P3]`` (W), sampled at the start of each period, or an
        ``(n, 3)`` array with one row per period. A model with fans also takes the fan
        duties after the powers (``(n, 3 + n_fans)``); without them the fans stay off.
    duration
        Simulated time (s); rounded to whole periods.
    x0
        Initial polar state (default: at rest, straight, ambient temperature).
    dt
        Control period (s); ignored for a plant (its own ``dt`` is used).
    method
        ``"adaptive"`` (CVODES) or ``"rk4"``.
    on_progress
        Called with ``(t simulated, duration)`` (s) after each chunk of periods.

    Returns
    -------
    SimResult
        ``n + 1`` samples at ``t = 0, dt, ..., n dt`` (the last row repeats the last input);
        with fans, ``fan_duty`` and ``fan_speed`` too.
    """
    if isinstance(model_or_plant, SimulatedPlant):
        model, integ = model_or_plant.model, model_or_plant.integrator
        if method is not None and Method(method) is not integ.method:
            integ = IntervalIntegrator(model, integ.dt, method, integ.substeps)
    elif isinstance(model_or_plant, WristModel):
        model = model_or_plant
        integ = IntervalIntegrator(model, dt, method or Method.ADAPTIVE)
    else:
        raise TypeError(f"expected a WristModel or SimulatedPlant, got {type(model_or_plant)}")
    dt = integ.dt
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    n = int(round(duration / dt))
    nf = model.n_fans
    U = sample_inputs(inputs, n, dt, nf)
    x0 = model.rest_state() if x0 is None else model.full_state(np.asarray(x0, dtype=float))
    xi = model.to_internal(x0)
    chunk = 250
    out = [xi[None, :]]
    for a, b in _chunks(n, chunk):
        X = integ.run(out[-1][-1], U[a:b])
        out.append(X)
        if on_progress is not None:
            on_progress(b * dt, n * dt)
    Xi = np.vstack(out)
    X = model.to_polar(Xi)
    t = dt * np.arange(n + 1)
    Uall = np.vstack([U, U[-1:]])
    meta = {"params": model.params.name, "model": repr(model), "method": integ.method.value,
            "dt_s": dt}
    if not nf:
        return SimResult(t, X, Uall, meta)
    duty = Uall[:, 3:].copy()  # in [0, 1]: sample_inputs refuses any other duty
    speed = X[:, 7:] if X.shape[1] > 7 else duty
    return SimResult(t, X[:, :7], Uall[:, :3], meta, duty, speed)
