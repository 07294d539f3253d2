"""The firmware's device-side thermal bound, in Python: for the emulator and the host.

The firmware (``firmware/src/therm.c``, docs/hardware.md §5) keeps per channel an upper
bound of the TCA temperature from the duty it applies, with compiled-in worst cases
(:data:`THERM`): it heats with the lowest thermal mass and cools with the highest, always
with the lowest conductance, the highest voltage and the lowest resistance, and cuts a
channel whose bound reaches ``T_max - margin``. :class:`ThermalBound` is that bound in
floats (the emulator serves it); :class:`HostBoundLimiter` is the host's copy, which caps
the powers a rig run sends so that the device never has to cut.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["THERM", "TWIN_THERM", "PWM_TOP", "ThermalBound", "therm_args", "check_therm",
           "HostBoundLimiter"]

#: PWM counter top of the firmware (phase-correct PWM, 8 kHz): duty -> OCR = d * TOP / 65535.
PWM_TOP = 1000

#: The firmware's compiled-in worst cases of the thermal bound (``firmware/src/config.h``:
#: THERM_LAMBDA_MIN_UW_PER_K, THERM_C_MIN/MAX_MJ_PER_K, THERM_V_MAX_MV, THERM_R_MIN_MOHM,
#: THERM_T_AMB_MAX_C, THERM_T_MAX_C, THERM_MARGIN_K, THERM_HYST_K, THERM_STEP_MS).
THERM = {"lambda_min_W_per_K": 0.01645, "c_min_J_per_K": 0.290, "c_max_J_per_K": 1.100,
         "v_max_V": 12.6, "r_min_ohm": 19.0, "t_amb_max_C": 35.0, "t_max_C": 150.0,
         "margin_K": 10.0, "hyst_K": 20.0, "step_s": 0.010}

#: The worst cases a firmware built for the digital twin would carry (``twin`` preset: C
#: 0.824 J/K x 0.97..1.03, lambda 0.0235 W/K x 0.96..1.05, each 5 % on the unsafe side):
#: ``rig emulate --therm c_min_J_per_K=0.76 ...``, for runs that are compared with a
#: simulation of the twin (the defaults cut a channel held at 80 % after 5.3 s).
TWIN_THERM = {"c_min_J_per_K": 0.76, "c_max_J_per_K": 0.89, "lambda_min_W_per_K": 0.0214}


def check_therm(values: dict[str, float], where: str = "--therm") -> dict[str, float]:
    """Worst cases that differ from :data:`THERM`, checked: known keys, finite values > 0.

    Raises
    ------
    ValueError
        Naming ``where`` and the key.
    """
    out = {}
    for k, v in values.items():
        if k not in THERM:
            raise ValueError(f"{where}: unknown key {k!r} (known: {', '.join(THERM)})")
        v = float(v)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{where}: {k} must be > 0, got {v:g}")
        out[k] = v
    return out


def therm_args(values: dict[str, float]) -> list[str]:
    """``rig emulate`` options for thermal-bound worst cases (``["--therm", "k=v", ...]``)."""
    return [a for k, v in values.items() for a in ("--therm", f"{k}={v:g}")]


class ThermalBound:
    """The firmware's per-channel worst-case temperature bound (``therm.c``), in floats.

    ``rise`` is the bound above the highest ambient (K). Each 10 ms step heats it toward
    the steady rise of the step's peak duty with the lowest thermal mass, or cools it with
    the highest, always with the lowest conductance, the highest voltage and the lowest
    resistance (exact exponential step; the firmware's integer version errs hot by < 0.25 K).

    Parameters
    ----------
    n
        Channels.
    constants
        Worst cases that differ from :data:`THERM` (checked by :func:`check_therm`).
    """

    def __init__(self, n: int, constants: dict[str, float] | None = None) -> None:
        c = {**THERM, **check_therm(dict(constants or {}), "device bound")}
        self.n = n
        lam = c["lambda_min_W_per_K"]
        self.ss_full_K = c["v_max_V"] ** 2 / c["r_min_ohm"] / lam
        self.a_heat = 1.0 - math.exp(-lam * c["step_s"] / c["c_min_J_per_K"])
        self.a_cool = 1.0 - math.exp(-lam * c["step_s"] / c["c_max_J_per_K"])
        self.cut_K = c["t_max_C"] - c["margin_K"] - c["t_amb_max_C"]
        self.rearm_K = self.cut_K - c["hyst_K"]
        self.t_amb_max_C = c["t_amb_max_C"]
        self.step_s = c["step_s"]
        self.rise = [0.0] * n
        self.held = 0

    @staticmethod
    def ocr(duty: int) -> int:
        """The firmware's OCR of a duty (rounded as in ``apply()``)."""
        return (int(duty) * PWM_TOP + 32767) // 65535

    def step(self, peak_duty: list[int]) -> int:
        """Advance one step with each channel's peak duty; returns the newly cut channels."""
        cut = 0
        for i in range(self.n):
            ss = min(self.ocr(peak_duty[i]), PWM_TOP) / PWM_TOP * self.ss_full_K
            r = self.rise[i]
            r = r + (ss - r) * (self.a_heat if r < ss else self.a_cool)
            self.rise[i] = r
            bit = 1 << i
            if r >= self.cut_K:
                if not self.held & bit:
                    cut |= bit
                self.held |= bit
            elif self.held & bit and r < self.rearm_K:
                self.held &= ~bit
        return cut

    def temperature_C(self, ch: int) -> float:
        """The bound of channel ``ch`` (°C)."""
        return self.t_amb_max_C + self.rise[ch]

    def cut_time_s(self, duty: int) -> float:
        """Closed-form time from a cold bound to the cut at a constant duty (inf: never)."""
        ss = min(self.ocr(duty), PWM_TOP) / PWM_TOP * self.ss_full_K
        if ss <= self.cut_K:
            return math.inf
        tau = -self.step_s / math.log(1.0 - self.a_heat)
        return -tau * math.log(1.0 - self.cut_K / ss)


class HostBoundLimiter:
    """The device's thermal bound tracked on the host, to keep every channel below its cut.

    Per control period the bound rises toward the steady rise of the held duty with the
    heating coefficient (or falls with the cooling one); :meth:`cap` is the largest power
    per channel whose bound stays ``margin_K`` below the device's cut at the end of the
    period (the bound is monotone within a period at constant duty), and :meth:`advance`
    moves the bound with the power actually sent. A bound still warm from an earlier run is
    not known to the host (it starts cold): the device then cuts and the run ends with
    THERMAL_LIMIT, safely.

    Parameters
    ----------
    n
        Channels.
    full_power_W
        Power per channel at 100 % duty as the host commands it (``V^2 / R`` of the model;
        one value or one per channel).
    dt
        Control period (s, device time).
    constants
        The device's worst cases (default :data:`THERM`; keys as in :data:`THERM`, partial
        dicts update it).
    margin_K
        Distance kept from the cut (K).
    """

    def __init__(self, n: int, full_power_W: float | np.ndarray, dt: float,
                 constants: dict[str, float] | None = None, margin_K: float = 2.0) -> None:
        self.bound = ThermalBound(n, constants)
        steps = max(1, int(round(dt / self.bound.step_s)))
        self.g_heat = 1.0 - (1.0 - self.bound.a_heat) ** steps
        self.g_cool = 1.0 - (1.0 - self.bound.a_cool) ** steps
        self.full_power_W = np.broadcast_to(np.asarray(full_power_W, float), (n,)).copy()
        self.limit_K = self.bound.cut_K - float(margin_K)
        self.rise = np.zeros(n)

    def cap(self) -> np.ndarray:
        """Largest power per channel (W) for the coming period."""
        ss_max = self.rise + (self.limit_K - self.rise) / self.g_heat
        frac = np.clip(ss_max / self.bound.ss_full_K, 0.0, 1.0)
        return frac * self.full_power_W

    def advance(self, sent_W: np.ndarray) -> None:
        """Move the bound over one period under the powers sent (W)."""
        ss = np.clip(np.asarray(sent_W, float) / self.full_power_W, 0.0, 1.0) * \
            self.bound.ss_full_K
        g = np.where(self.rise < ss, self.g_heat, self.g_cool)
        self.rise = self.rise + (ss - self.rise) * g

    def temperature_C(self) -> np.ndarray:
        """The tracked bound per channel (°C)."""
        return self.bound.t_amb_max_C + self.rise
