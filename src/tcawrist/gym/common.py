"""What the wrist and the arm environments share: options, checks, the guarded step and
the reward's heat penalty."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, TypeVar

import numpy as np

__all__ = ["merge_options", "check_positive", "check_non_negative", "check_preview",
           "guarded_step", "heat_penalty"]

C = TypeVar("C")


def merge_options(env: str, config: C, options: dict[str, Any]) -> C:
    """``config`` with the fields named in ``options`` replaced (TypeError for any other)."""
    if not options:
        return config
    known = {f.name for f in dataclasses.fields(config)}  # type: ignore[arg-type]
    unknown = sorted(set(options) - known)
    if unknown:
        raise TypeError(f"{env}: unknown option(s) {unknown} (known: "
                        f"{', '.join(sorted(known))})")
    return dataclasses.replace(config, **options)  # type: ignore[type-var]


def check_positive(config: Any, *names: str) -> None:
    """ValueError unless every named field is finite and > 0."""
    for name in names:
        v = getattr(config, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{type(config).__name__}.{name} must be > 0, got {v}")


def check_non_negative(config: Any, *names: str) -> None:
    """ValueError unless every named field is finite and >= 0."""
    for name in names:
        v = getattr(config, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{type(config).__name__}.{name} must be >= 0, got {v}")


def check_preview(config: Any) -> None:
    """ValueError unless every ``preview_s`` offset is a finite time > 0."""
    if any(not (math.isfinite(p) and p > 0) for p in config.preview_s):
        raise ValueError(f"{type(config).__name__}.preview_s must be times > 0 s, got "
                         f"{config.preview_s}")


def guarded_step(action: Any, p_max: np.ndarray, guard: Any, plant: Any, filtered: bool,
                 advance_guard: bool) -> np.ndarray:
    """Apply an action (fractions of ``p_max`` in ``[0, 1]``; outside clipped, NaN 0 W)
    through the guard (when ``filtered``) to the plant; return the applied powers (W).

    The guard's estimate advances with the applied powers when ``advance_guard``.
    """
    a = np.asarray(action, dtype=float).reshape(p_max.shape)
    u = np.minimum(np.maximum(a, 0.0), 1.0) * p_max
    if not np.isfinite(u).all():  # NaN: no power on that channel
        u = np.where(np.isfinite(u), u, 0.0)
    if filtered:
        u = guard.filter(u)
    applied = plant.apply(u)
    if advance_guard:
        guard.advance(applied)
    return applied


def heat_penalty(temperatures: np.ndarray, t_soft: float, margin_K: float) -> float:
    """``sum(max(0, (T - t_soft) / margin)^2)`` over the channels (true temperatures)."""
    over = np.asarray(temperatures, float) - t_soft
    if over.max() <= 0:
        return 0.0
    return float(np.sum((np.maximum(over, 0.0) / margin_K) ** 2))
