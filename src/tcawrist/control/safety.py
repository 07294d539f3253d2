"""`ThermalGuard`: keeps every TCA below ``T_max`` whatever a controller asks for.

The TCA temperature is not measured (the paper computes it "within the controller using
the thermodynamic model Eq. (1)"), so the guard runs that model on the host, open loop,
driven by the powers the plant reports as *applied* (after its own duty caps). With the
exact step of :class:`~tcawrist.model.thermal.ThermalStep`, ``T+ <= T_max - margin``
holds for every power below :meth:`~tcawrist.model.thermal.ThermalStep.power_bound`.

Each channel's request is capped by that bound and clipped to ``[0, P_max]``; NaN or
infinite requests become 0 W. The temperature bound holds for the guard's model; a plant
whose TCAs heat faster than the model (smaller ``C_th`` or ``lambda``) may run hotter,
which is what ``margin_K`` and ``conductance_scale`` (< 1: assume worse cooling than the
model) are for.

:class:`ThermalMemory` persists the guard's last estimate with its wall-clock time, so
that a run started right after another one starts from the hot TCAs, cooled by the time
in between, instead of from ambient.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.model.thermal import ThermalStep
from tcawrist.params import WristParams

__all__ = ["ThermalGuard", "ThermalMemory", "ThermalMemoryError", "relaxed_conductance_scale",
           "MIN_TIME_SCALE"]

#: Shortest plant time constant, relative to the model's, that a learned bound may claim
#: (a conductance 4x the model's at the model's thermal mass: strong airflow).
MIN_TIME_SCALE = 0.25


def relaxed_conductance_scale(conductance_scale: float, thermal_mass_scale: float,
                              time_scale: float | None) -> float:
    """The guard's conductance scale once the plant's time constant is known to be short.

    A guard whose thermal mass is ``thermal_mass_scale C_th`` (a lower bound on the plant's)
    and whose time constant is ``time_scale tau`` (an upper bound on the plant's) bounds the
    plant's temperature from above for every power sequence: where the two temperatures meet,
    the guard's rises faster (smaller mass) and falls slower (longer time constant). Its
    conductance is then ``thermal_mass_scale / time_scale`` of the model's. The result never
    goes below the guard's own ``conductance_scale`` (a learned bound only relaxes the guard,
    and only where the plant cools faster than the model); ``None`` or a non-finite bound
    gives ``conductance_scale``; a bound below :data:`MIN_TIME_SCALE` counts as that.
    """
    if time_scale is None or not math.isfinite(time_scale) or time_scale <= 0:
        return conductance_scale
    return max(conductance_scale, thermal_mass_scale / max(time_scale, MIN_TIME_SCALE))


class ThermalGuard:
    """Per-channel power limiter with a host-side thermal model (Eq. 1).

    Parameters
    ----------
    params
        Parameter set of the *controller's* model (lumped per-side values,
        :meth:`~tcawrist.params.WristParams.effective_tca`: TCA count and wind factor).
    dt
        Control period (s).
    margin_K
        Keep the predicted temperature at least this far below ``T_max`` (K).
    conductance_scale
        Factor on the model's conductances used by the guard (``<= 1`` is conservative:
        the guard assumes the TCAs cool more slowly than the model says).
    thermal_mass_scale
        Factor on the model's thermal masses (``<= 1``: the guard assumes they heat
        faster). :meth:`for_model_error` sets both from a relative model error.
    nominal
        The model's unscaled thermal step per channel (default: the wrist's three channels
        of ``params``; an arm passes its 3N).

    Attributes
    ----------
    temperatures : ndarray (n,)
        Current temperature estimate (°C).
    clipped : ndarray (n,) of bool
        Which channels the last :meth:`filter` reduced (or raised from below 0 / NaN).
    clip_count : int
        Channel-periods clipped since :meth:`reset`.
    """

    def __init__(self, params: WristParams, dt: float = 0.1, margin_K: float = 0.0,
                 conductance_scale: float = 1.0, thermal_mass_scale: float = 1.0, *,
                 nominal: ThermalStep | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"ThermalGuard: dt must be > 0 s, got {dt}")
        if not 0 <= margin_K < params.supply.max_temperature_C - params.environment.ambient_C:
            raise ValueError(f"ThermalGuard: margin_K must be in [0, T_max - T_amb), got "
                             f"{margin_K}")
        for name, v in (("conductance_scale", conductance_scale),
                        ("thermal_mass_scale", thermal_mass_scale)):
            if not 0 < v <= 1:
                raise ValueError(f"ThermalGuard: {name} must be in (0, 1], got {v}")
        self.dt = float(dt)
        nominal = ThermalStep.of(params, self.dt) if nominal is None else nominal
        self._nominal = nominal
        self.conductance_scale = float(conductance_scale)
        self.thermal_mass_scale = float(thermal_mass_scale)
        self.thermal = ThermalStep(nominal.lam * conductance_scale,
                                   nominal.c_th * thermal_mass_scale, nominal.ambient, self.dt)
        #: the guard's own model; :attr:`thermal` is the one in use (relaxed by
        #: :meth:`set_time_scale`)
        self.base_thermal = self.thermal
        #: the conductance scale in use (above ``conductance_scale`` after a learned bound)
        self.active_conductance_scale = self.conductance_scale
        self.model_error = 1.0 - min(conductance_scale, thermal_mass_scale)
        self.n = self.thermal.lam.size
        self.t_amb = self.thermal.ambient
        self.t_max = params.supply.max_temperature_C
        self.margin_K = float(margin_K)
        self.p_max = np.full(self.n, params.max_power_W)
        self.temperatures = np.full(self.n, self.t_amb)
        self.clipped = np.zeros(self.n, dtype=bool)
        self.clip_count = 0

    @classmethod
    def for_model_error(cls, params: WristParams, dt: float, error: float,
                        margin_K: float = 0.0) -> ThermalGuard:
        """A guard safe for TCAs whose conductance and thermal mass may each be lower than
        the model's by the fraction ``error`` (0.3: -30 %).

        Its model takes both at ``1 - error``: the same time constant as the model, and the
        steady temperature of the least-cooled TCA, so a held power never takes such a TCA
        past ``T_max``; it costs the nominal TCA ``error`` of its temperature range.
        """
        if not 0 <= error < 1:
            raise ValueError(f"ThermalGuard: the model error must be in [0, 1), got {error}")
        return cls(params, dt, margin_K, 1.0 - error, 1.0 - error)

    def reset(self, temperatures: Any = None) -> None:
        """Set the estimate (default: ambient), return to the guard's own model (no learned
        bound) and clear the clip flags and count."""
        self.thermal = self.base_thermal
        self.active_conductance_scale = self.conductance_scale
        if temperatures is None:
            self.temperatures = np.full(self.n, self.t_amb)
        else:
            T = np.asarray(temperatures, float).reshape(self.n)
            if not np.all(np.isfinite(T)):
                raise ValueError(f"ThermalGuard.reset: temperatures must be finite, got {T}")
            self.temperatures = np.maximum(T, self.t_amb)
        self.clipped = np.zeros(self.n, dtype=bool)
        self.clip_count = 0

    def set_time_scale(self, time_scale: float | None) -> None:
        """Use a learned upper bound on the plant's thermal time constant (relative to the
        model's), e.g. :meth:`tcawrist.control.estimators.ThermalEkf.time_scale_bound`.

        The guard keeps its thermal mass (the lower bound on the plant's) and takes the
        conductance of :func:`relaxed_conductance_scale`: more power where the plant is known
        to cool faster than the model (airflow), never less than without the bound. ``None``
        returns to the guard's own model. The estimate is kept: it was an upper bound of the
        plant's temperature and the new model goes on from there. A tighter model is taken at
        once, a looser one only once it moved by more than 1 %.
        """
        if self.time_scale_changes(time_scale):
            g = relaxed_conductance_scale(self.conductance_scale, self.thermal_mass_scale,
                                          time_scale)
            nominal = self._nominal
            self.thermal = ThermalStep(nominal.lam * g, nominal.c_th * self.thermal_mass_scale,
                                       nominal.ambient, self.dt)
            self.active_conductance_scale = g

    def time_scale_changes(self, time_scale: float | None) -> bool:
        """Whether :meth:`set_time_scale` with ``time_scale`` would change the guard's model
        (a tighter one at once, a looser one by more than 1 %)."""
        g = relaxed_conductance_scale(self.conductance_scale, self.thermal_mass_scale,
                                      time_scale)
        cur = self.active_conductance_scale
        return g < cur or g > cur * 1.01

    def set_power_limits(self, upper_W: Any) -> None:
        """Lower the per-channel power limit to what the plant can apply (W)."""
        up = np.asarray(upper_W, float).reshape(self.n)
        self.p_max = np.minimum(np.full(self.n, self.p_max), up)

    def limit(self) -> np.ndarray:
        """Largest power per channel (W) for the coming period, in ``[0, P_max]``."""
        cap = self.thermal.power_bound(self.temperatures, self.t_max - self.margin_K)
        return np.minimum(np.maximum(cap, 0.0), self.p_max)  # np.clip, without its overhead

    def predict(self, u: Any) -> np.ndarray:
        """Temperatures (°C) one period after holding ``u`` (W), without updating."""
        return self.thermal.step(self.temperatures, np.asarray(u, float).reshape(self.n))

    def filter(self, u: Any) -> np.ndarray:
        """A safe version of the request (W): finite, in ``[0, min(P_max, bound)]``.

        Does not advance the estimate: call :meth:`advance` with what the plant applied.
        """
        req = np.asarray(u, float).reshape(self.n)
        if all(map(math.isfinite, req.tolist())):  # the common case, on plain floats
            want = req
            safe = np.minimum(np.minimum(np.maximum(want, 0.0), self.p_max), self.limit())
            self.clipped = np.abs(safe - want) > 1e-12
        else:
            finite = np.isfinite(req)
            want = np.where(finite, req, 0.0)
            safe = np.minimum(np.minimum(np.maximum(want, 0.0), self.p_max), self.limit())
            self.clipped = ~finite | (np.abs(safe - want) > 1e-12)
        self.clip_count += int(np.count_nonzero(self.clipped))
        return safe

    def advance(self, u_applied: Any) -> np.ndarray:
        """Advance the estimate by one period under the powers actually applied (W)."""
        self.temperatures = self.predict(u_applied)
        return self.temperatures

    def apply(self, u: Any) -> np.ndarray:
        """:meth:`filter` then :meth:`advance` with the filtered powers (a plant that
        applies exactly what it is sent)."""
        safe = self.filter(u)
        self.advance(safe)
        return safe

    def __repr__(self) -> str:
        tau = float(np.mean(self.thermal.time_constant_s))
        return (f"ThermalGuard(T_max={self.t_max:g} C, margin={self.margin_K:g} K, "
                f"P_max={float(np.max(self.p_max)):g} W, tau={tau:.1f} s)")


class ThermalMemoryError(ValueError):
    """A thermal memory file is unreadable; the message names the file and the problem."""


class ThermalMemory:
    """The guard's last temperature estimate of a rig, persisted with its time.

    :meth:`recall` returns the remembered temperatures cooled at zero power over the wall
    time since they were saved, with the guard's (conservative) thermal model, and never
    below ambient. Without a file (a rig never run) it returns ``None``: ambient.

    Parameters
    ----------
    path
        JSON file (written atomically).
    clock
        Wall clock in seconds (``time.time``; a test hook).
    """

    def __init__(self, path: str | Path, clock: Any = time.time) -> None:
        self.path = Path(path)
        self.clock = clock

    def save(self, temperatures: Any) -> None:
        """Remember ``temperatures`` (°C) as of now."""
        T = [float(v) for v in np.asarray(temperatures, float).ravel()]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".part")
        tmp.write_text(json.dumps({"temperatures_C": T, "saved_at_s": float(self.clock())}))
        os.replace(tmp, self.path)

    def recall(self, guard: ThermalGuard) -> np.ndarray | None:
        """The remembered estimate cooled to now (°C), or None if nothing is remembered."""
        if not self.path.exists():
            return None
        try:
            d = json.loads(self.path.read_text())
            T = np.asarray(d["temperatures_C"], float)
            saved = float(d["saved_at_s"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ThermalMemoryError(f"{self.path}: unreadable thermal memory ({exc}); delete "
                                     f"it only once the TCAs are at ambient") from None
        if T.shape != (guard.n,) or not np.all(np.isfinite(T)):
            raise ThermalMemoryError(f"{self.path}: expected {guard.n} finite temperatures, "
                                     f"got {T.tolist()}")
        elapsed = self.clock() - saved
        if elapsed < 0:  # clock went back: assume no cooling at all (safe side)
            elapsed = 0.0
        return np.maximum(guard.base_thermal.cool(T, elapsed), guard.t_amb)
