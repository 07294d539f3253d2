"""Parameter sets of a TCA wrist: frozen dataclasses in SI units, loaded from TOML.

A parameter file is user-facing, so its keys carry the unit of the value written in it
(``rest_length_mm = 100``, ``plate_mass_g = 70``); the loader converts every value to SI
once, validates it and returns an immutable :class:`WristParams` whose field names carry
the SI unit (``rest_length_m``). Temperatures are in degrees Celsius everywhere.

Use :func:`load` with a preset name (``"paper"``, ``"twin"``, see :func:`presets`) or a path.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "ParameterError",
    "TcaParams",
    "GeometryParams",
    "MassParams",
    "EnvironmentParams",
    "SupplyParams",
    "TwinEffects",
    "FanPlacement",
    "FanParams",
    "twin_fan",
    "WristParams",
    "load",
    "loads",
    "presets",
    "to_toml",
    "check_consistency",
    "read_text_file",
]


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names the key and the reason."""


# --------------------------------------------------------------------------- checks
def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


#: Plausible ambient temperatures of a lab (°C).
AMBIENT_RANGE_C = (-40.0, 60.0)
#: Smallest admissible gap between T_max and the ambient (K): below it the guard cannot
#: let any power through.
MIN_HEADROOM_K = 10.0
#: Largest T_max accepted (°C): the TCAs are polymer fibres (nylon melts near 220 °C).
MAX_TEMPERATURE_LIMIT_C = 300.0
#: Accepted supply voltage (V): the rig's low-voltage MOSFET stage (docs/hardware.md).
SUPPLY_RANGE_V = (0.1, 60.0)
#: Accepted full-power dissipation of one TCA, V^2/R (W).
POWER_RANGE_W = (0.01, 500.0)


def _celsius_slip(v: float) -> str:
    """A guess of the unit slip behind an implausible temperature in °C."""
    if v < -273.15:
        return " (below absolute zero, -273.15 °C)"
    if 200.0 <= v <= 400.0:
        return f" (it looks like kelvin: {v:g} K = {v - 273.15:.4g} °C)"
    if 400.0 < v <= 800.0 and AMBIENT_RANGE_C[0] <= (v - 32) / 1.8 - 273.15 <= 300:
        return " (it looks like a temperature in kelvin or fahrenheit)"
    if 60.0 < v <= 140.0:
        return f" (if this is fahrenheit: {(v - 32) / 1.8:.4g} °C)"
    return ""


def _ambient(v: float) -> str | None:
    lo, hi = AMBIENT_RANGE_C
    if lo <= v <= hi:
        return None
    return f"{v:g} °C is not a plausible ambient temperature ({lo:g}..{hi:g} °C){_celsius_slip(v)}"


def _t_max(v: float) -> str | None:
    if v <= 0:
        return "must be > 0"
    if v > MAX_TEMPERATURE_LIMIT_C:
        slip = (f" (it looks like kelvin: {v:g} K = {v - 273.15:.4g} °C)"
                if v - 273.15 <= MAX_TEMPERATURE_LIMIT_C else "")
        return (f"{v:g} °C is above {MAX_TEMPERATURE_LIMIT_C:g} °C, beyond any polymer "
                f"TCA{slip}")
    return None


def _supply(v: float) -> str | None:
    lo, hi = SUPPLY_RANGE_V
    if lo <= v <= hi:
        return None
    slip = (f" (it looks like millivolts: {v:g} mV = {v / 1e3:g} V)"
            if v > hi and lo <= v / 1e3 <= hi else "")
    return f"{v:g} V is outside the rig's low-voltage range {lo:g}..{hi:g} V{slip}"


def _count(v: int) -> str | None:
    return None if 1 <= v <= 8 else "must be an integer in [1, 8]"


def _scale3(v: tuple[float, ...]) -> str | None:
    return None if all(x > 0 for x in v) else "every factor must be > 0"


def _inertia3(v: tuple[float, ...]) -> str | None:
    return None if all(x > 0 for x in v) else "every principal inertia must be > 0"


def _p(toml: str, scale: float = 1.0, check: Callable[[Any], str | None] | None = None,
       kind: type = float, n: int = 0, doc: str = "") -> Any:
    """Field metadata: TOML key, factor from the file's unit to SI, check, kind, length."""
    return field(metadata={"toml": toml, "scale": scale, "check": check, "kind": kind,
                           "n": n, "doc": doc})


def _popt(toml: str, default: Any, scale: float = 1.0,
          check: Callable[[Any], str | None] | None = None, kind: type = float, n: int = 0,
          doc: str = "") -> Any:
    """Like :func:`_p` for an optional key with a default (given in SI)."""
    return field(default=default, metadata={"toml": toml, "scale": scale, "check": check,
                                            "kind": kind, "n": n, "doc": doc})


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class TcaParams:
    """One twisted-and-coiled actuator (Eqs. 1-2 of the paper), for a single TCA.

    The wrist may mount ``count_per_side`` identical TCAs in parallel at each attachment
    point; :meth:`WristParams.effective_tca` gives the lumped equivalent.
    """

    stiffness_N_per_m: float = _p("stiffness_N_per_m", check=_positive, doc="spring constant k")
    damping_N_s_per_m: float = _p("damping_N_s_per_m", check=_non_negative, doc="damping b")
    thermal_force_N_per_K: float = _p("thermal_force_mN_per_K", 1e-3, _positive,
                                      doc="temperature coefficient c of the tension")
    resistance_ohm: float = _p("resistance_ohm", check=_positive, doc="electrical resistance R")
    thermal_mass_J_per_K: float = _p("thermal_mass_J_per_K", check=_positive,
                                     doc="thermal mass C_th")
    conductance_W_per_K: float = _p("conductance_W_per_K", check=_positive,
                                    doc="absolute thermal conductivity lambda (still air)")
    rest_length_m: float = _p("rest_length_mm", 1e-3, _positive, doc="original length L0")
    count_per_side: int = _popt("count_per_side", 1, check=_count, kind=int,
                                doc="TCAs mounted in parallel at each attachment point")


@dataclass(frozen=True)
class GeometryParams:
    """Mechanism geometry (Table 'para'): plate distance, plate radius, long link."""

    plate_distance_m: float = _p("plate_distance_mm", 1e-3, _positive, doc="h, |p_o p_e|")
    plate_radius_m: float = _p("plate_radius_mm", 1e-3, _positive, doc="r, TCA attachment radius")
    long_link_length_m: float = _p("long_link_length_mm", 1e-3, _positive, doc="l2")


@dataclass(frozen=True)
class MassParams:
    """Masses and inertias of the moving parts."""

    plate_mass_kg: float = _p("plate_mass_g", 1e-3, _positive, doc="end plate mass M")
    link_mass_kg: float = _p("link_mass_g", 1e-3, _positive, doc="mass m of one long link")
    link_inertia_kg_m2: tuple[float, float, float] = _p(
        "link_inertia_kg_mm2", 1e-6, _inertia3, kind=tuple, n=3,
        doc="principal inertia of a long link about its centre, (perp, axis, perp)")
    payload_kg: float = _popt("payload_g", 0.0, 1e-3, _non_negative,
                              doc="point payload on the end plate")
    payload_offset_m: float = _popt("payload_offset_mm", 0.0, 1e-3, _non_negative,
                                    doc="payload height above the end plate centre")


@dataclass(frozen=True)
class EnvironmentParams:
    """Ambient conditions."""

    ambient_C: float = _p("ambient_C", check=_ambient, doc="ambient temperature T_amb")
    gravity_m_per_s2: float = _popt("gravity_m_per_s2", 9.8, check=_non_negative)
    wind_factor: float = _popt("wind_factor", 1.0, check=_positive,
                               doc="airflow multiplier on the conductance lambda")


@dataclass(frozen=True)
class SupplyParams:
    """Power supply and the safe operating range of the TCAs."""

    supply_voltage_V: float = _popt("supply_voltage_V", 12.0, check=_supply)
    max_temperature_C: float = _popt("max_temperature_C", 150.0, check=_t_max,
                                     doc="T_max, hottest safe TCA temperature")


@dataclass(frozen=True)
class TwinEffects:
    """Unmodelled effects a digital-twin plant may add on top of the nominal model.

    All default to "off" (the nominal model). Scale factors multiply the per-TCA values.
    """

    joint_friction_N_m: float = _popt("joint_friction_N_m", 0.0, check=_non_negative,
                                      doc="Coulomb friction torque on the tilt")
    friction_velocity_rad_s: float = _popt("friction_velocity_rad_s", 0.02, check=_positive,
                                           doc="velocity scale of the smooth Coulomb law")
    stiffness_scale: tuple[float, float, float] = _popt(
        "stiffness_scale", (1.0, 1.0, 1.0), check=_scale3, kind=tuple, n=3)
    thermal_force_scale: tuple[float, float, float] = _popt(
        "thermal_force_scale", (1.0, 1.0, 1.0), check=_scale3, kind=tuple, n=3)
    conductance_scale: tuple[float, float, float] = _popt(
        "conductance_scale", (1.0, 1.0, 1.0), check=_scale3, kind=tuple, n=3)
    thermal_mass_scale: tuple[float, float, float] = _popt(
        "thermal_mass_scale", (1.0, 1.0, 1.0), check=_scale3, kind=tuple, n=3)
    convection_per_K: float = _popt("convection_per_K", 0.0, check=_non_negative,
                                    doc="lambda grows as lambda*(1 + kappa*(T - T_amb))")

    @property
    def is_nominal(self) -> bool:
        """True when every effect is off."""
        return self == TwinEffects()


class FanPlacement(enum.Enum):
    """Where the cooling fans sit: one per channel (TCA side) or one for all three."""

    PER_TCA = "per_tca"
    SHARED = "shared"


#: Largest fan gain accepted anywhere (``[fan] max_gain``, the CLI's ``--fan-gain``, the
#: fan fit's bounds): a fan multiplies the still-air conductance by at most ~20.
MAX_FAN_GAIN = 20.0
#: Accepted exponent ``m`` of the fan law ``g = g_max s^m`` (Nu ~ Re^m, m ~ 0.5).
FAN_EXPONENT_RANGE = (0.1, 1.5)


def _fan_gain(v: float) -> str | None:
    if v < 0:
        return "must be >= 0"
    return None if v <= MAX_FAN_GAIN else (
        f"must be <= {MAX_FAN_GAIN:g} (a fan multiplies the still-air conductance by at most "
        f"~{MAX_FAN_GAIN:g}; docs/fans.md)")


def _fan_exponent(v: float) -> str | None:
    lo, hi = FAN_EXPONENT_RANGE
    return None if lo <= v <= hi else (
        f"must be in [{lo:g}, {hi:g}] (forced convection over a cylinder: Nu ~ Re^m, m ~ 0.5)")


#: Accepted electrical power of one fan at full duty (W).
FAN_POWER_RANGE_W = (0.0, 50.0)


def _fan_power(v: float) -> str | None:
    lo, hi = FAN_POWER_RANGE_W
    return None if lo <= v <= hi else f"must be in [{lo:g}, {hi:g}] W"


def _fan_scale3(v: tuple[float, ...]) -> str | None:
    return None if all(0 <= x <= 2 for x in v) else "every factor must be in [0, 2]"


def _fan_neighbour(v: float) -> str | None:
    return None if 0 <= v < 0.5 else (
        "must be in [0, 0.5) (the fan's own TCA keeps 1 - 2 x this fraction of its flow)")


@dataclass(frozen=True)
class FanParams:
    """Cooling fans as control inputs (optional ``[fan]`` section; docs/fans.md).

    Forced convection raises each channel's conductance to ``lambda_0 (1 + g(s))`` with
    ``g(s) = max_gain * s**exponent``, where ``s`` in [0, 1] is the fan speed, which follows
    the PWM command ``v`` with a first-order lag of ``spin_up_s``. Without the section a
    parameter set has no fans (``WristParams.fan is None``).
    """

    placement: FanPlacement = _popt("placement", FanPlacement.PER_TCA, kind=FanPlacement,
                                    doc="per_tca (one fan per channel) or shared (one fan)")
    max_gain: float = _popt("max_gain", 0.7, check=_fan_gain,
                            doc="g_max: relative conductance increase at full duty")
    exponent: float = _popt("exponent", 0.5, check=_fan_exponent,
                            doc="m in g = g_max v^m (Nu ~ Re^m, air speed ~ duty)")
    spin_up_s: float = _popt("spin_up_s", 0.5, check=_non_negative,
                             doc="first-order time constant of the fan speed")
    power_W: float = _popt("power_W", 1.0, check=_fan_power,
                           doc="electrical power of one fan at full duty")
    gain_scale: tuple[float, float, float] = _popt(
        "gain_scale", (1.0, 1.0, 1.0), check=_fan_scale3, kind=tuple, n=3,
        doc="per-TCA factor on max_gain (twin: fan-to-fan and mounting spread)")
    neighbour_fraction: float = _popt(
        "neighbour_fraction", 0.0, check=_fan_neighbour,
        doc="per_tca: fraction of each fan's cooling gain reaching each other TCA")

    def __post_init__(self) -> None:
        if not isinstance(self.placement, FanPlacement):  # "shared" from Python code
            try:
                object.__setattr__(self, "placement", FanPlacement(self.placement))
            except ValueError:
                raise ValueError(f"FanParams.placement: expected one of "
                                 f"{', '.join(p.value for p in FanPlacement)}, got "
                                 f"{self.placement!r}") from None

    @property
    def count(self) -> int:
        """Number of fans: 3 (one per channel) or 1 (shared)."""
        return 3 if self.placement is FanPlacement.PER_TCA else 1


#: The twin's fan effects (:func:`twin_fan`): per-TCA gain spread and airflow coupling.
#: A 40 mm fan's flow differs by a few per cent from unit to unit and by mounting; a jet
#: aimed at one TCA spreads, and about a twentieth of its cooling gain reaches each neighbour
#: 120° away (docs/fans.md, "The twin").
TWIN_FAN_GAIN_SCALE: tuple[float, float, float] = (1.04, 0.92, 0.97)
TWIN_FAN_NEIGHBOUR_FRACTION = 0.05


def twin_fan(fan: FanParams) -> FanParams:
    """The twin's version of a ``[fan]`` section: the twin's gain spread (on top of the
    section's own) and neighbour coupling (per-TCA fans only; a shared fan has none)."""
    scale = tuple(a * b for a, b in zip(fan.gain_scale, TWIN_FAN_GAIN_SCALE, strict=True))
    frac = TWIN_FAN_NEIGHBOUR_FRACTION if fan.placement is FanPlacement.PER_TCA else 0.0
    return dataclasses.replace(fan, gain_scale=scale,
                               neighbour_fraction=max(fan.neighbour_fraction, frac))


_SECTIONS: dict[str, type] = {
    "tca": TcaParams,
    "geometry": GeometryParams,
    "mass": MassParams,
    "environment": EnvironmentParams,
    "supply": SupplyParams,
    "twin": TwinEffects,
}
_OPTIONAL_SECTIONS = {"supply", "twin"}


@dataclass(frozen=True)
class WristParams:
    """A complete, validated parameter set of one wrist module (SI units)."""

    name: str
    tca: TcaParams
    geometry: GeometryParams
    mass: MassParams
    environment: EnvironmentParams
    supply: SupplyParams = field(default_factory=SupplyParams)
    twin: TwinEffects = field(default_factory=TwinEffects)
    description: str = ""
    fan: FanParams | None = None

    def __post_init__(self) -> None:
        g = self.geometry
        if 2 * g.plate_radius_m >= g.long_link_length_m:
            raise ParameterError(
                "geometry.long_link_length_mm: l2 sin(delta0) = 2r has no solution for "
                f"2r = {2e3 * g.plate_radius_m:g} mm >= l2 = {1e3 * g.long_link_length_m:g} mm")

    # ----------------------------------------------------------------- derived values
    @property
    def link_rest_angle_rad(self) -> float:
        """delta0 from l2 sin(delta0) = 2r (Eq. 'l2' of the paper)."""
        g = self.geometry
        return math.asin(2 * g.plate_radius_m / g.long_link_length_m)

    @property
    def resistance_per_side_ohm(self) -> float:
        """Electrical resistance seen by one channel (n TCAs wired in parallel)."""
        return self.tca.resistance_ohm / self.tca.count_per_side

    @property
    def max_power_W(self) -> float:
        """P_max = V^2 / R of one channel."""
        return self.supply.supply_voltage_V**2 / self.resistance_per_side_ohm

    @property
    def thermal_time_constant_s(self) -> float:
        """C_th / lambda (independent of the TCA count and of the per-TCA scales' mean)."""
        return self.tca.thermal_mass_J_per_K / (
            self.tca.conductance_W_per_K * self.environment.wind_factor)

    def effective_tca(self) -> dict[str, tuple[float, float, float]]:
        """Lumped per-side actuator values (index = TCA 1..3), SI.

        ``count_per_side = n`` identical TCAs in parallel at one attachment point, driven
        by one channel in electrical parallel, act as one actuator with ``n k``, ``n b``,
        ``n c``, ``n C_th``, ``n lambda`` and resistance ``R / n`` (docs/model.md). The twin
        scale factors and the wind factor are applied here.
        """
        t, w, n = self.tca, self.twin, self.tca.count_per_side
        lam = t.conductance_W_per_K * self.environment.wind_factor
        return {
            "k": tuple(n * t.stiffness_N_per_m * s for s in w.stiffness_scale),
            "b": (n * t.damping_N_s_per_m,) * 3,
            "c": tuple(n * t.thermal_force_N_per_K * s for s in w.thermal_force_scale),
            "C_th": tuple(n * t.thermal_mass_J_per_K * s for s in w.thermal_mass_scale),
            "lam": tuple(n * lam * s for s in w.conductance_scale),
        }

    def replace(self, **sections: Any) -> WristParams:
        """Return a copy with whole sections or section fields replaced.

        ``p.replace(mass={"payload_kg": 0.05})`` or ``p.replace(twin=TwinEffects())``.
        """
        changes: dict[str, Any] = {}
        for key, value in sections.items():
            if isinstance(value, Mapping):
                current = getattr(self, key)
                bad = set(value) - {f.name for f in dataclasses.fields(current)}
                if bad:
                    raise ParameterError(f"{key}: unknown field(s) {sorted(bad)}")
                changes[key] = dataclasses.replace(current, **value)
            else:
                changes[key] = value
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------- loading
def _convert(section: str, f: dataclasses.Field, raw: Any) -> Any:
    meta = f.metadata
    key = f"{section}.{meta['toml']}"
    kind, n, scale = meta["kind"], meta["n"], meta["scale"]
    if kind is tuple:
        if not isinstance(raw, list) or len(raw) != n:
            raise ParameterError(f"{key}: expected a list of {n} numbers, got {raw!r}")
        vals = []
        for x in raw:
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise ParameterError(f"{key}: expected numbers, got {x!r}")
            if not math.isfinite(x):
                raise ParameterError(f"{key}: must be finite, got {x!r}")
            vals.append(float(x) * scale)
        value: Any = tuple(vals)
    elif isinstance(kind, type) and issubclass(kind, enum.Enum):
        known = [m.value for m in kind]
        if raw not in known:
            raise ParameterError(f"{key}: expected one of {known}, got {raw!r}")
        value = kind(raw)
    elif kind is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ParameterError(f"{key}: expected an integer, got {raw!r}")
        value = raw
    else:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ParameterError(f"{key}: expected a number, got {type(raw).__name__} {raw!r}")
        if not math.isfinite(raw):
            raise ParameterError(f"{key}: must be finite, got {raw!r}")
        value = float(raw) * scale
    check = meta["check"]
    if check is not None:
        reason = check(value)
        if reason:
            raise ParameterError(f"{key}: {reason}, got {raw!r}")
    return value


def _section(name: str, cls: type, table: Any) -> Any:
    if not isinstance(table, Mapping):
        raise ParameterError(f"{name}: expected a table, got {table!r}")
    fields = {f.metadata["toml"]: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ParameterError(f"{name}.{unknown[0]}: unknown key (known: {', '.join(fields)})")
    kwargs = {}
    for toml_key, f in fields.items():
        if toml_key in table:
            kwargs[f.name] = _convert(name, f, table[toml_key])
        elif f.default is dataclasses.MISSING:
            raise ParameterError(f"{name}.{toml_key}: missing key")
    return cls(**kwargs)


def from_dict(data: Mapping[str, Any], name: str = "custom") -> WristParams:
    """Build a validated :class:`WristParams` from a parsed TOML mapping."""
    top = {"name", "description", "fan", *_SECTIONS}
    unknown = sorted(set(data) - top)
    if unknown:
        raise ParameterError(f"{unknown[0]}: unknown key (known: {', '.join(sorted(top))})")
    sections = {}
    for sec, cls in _SECTIONS.items():
        if sec in data:
            sections[sec] = _section(sec, cls, data[sec])
        elif sec in _OPTIONAL_SECTIONS:
            sections[sec] = cls()
        else:
            raise ParameterError(f"{sec}: missing section")
    pname = data.get("name", name)
    desc = data.get("description", "")
    if not isinstance(pname, str) or not isinstance(desc, str):
        raise ParameterError("name/description: expected strings")
    fan = _section("fan", FanParams, data["fan"]) if "fan" in data else None
    p = WristParams(name=pname, description=desc, fan=fan, **sections)
    check_consistency(p)
    return p


def check_consistency(p: WristParams) -> None:
    """Cross-checks between sections of a parameter set read from a file.

    * ``supply.max_temperature_C`` at least :data:`MIN_HEADROOM_K` above the ambient (else
      the thermal guard can let no power through, and the loop cannot start);
    * the full-power dissipation ``V^2 / R`` of one TCA in :data:`POWER_RANGE_W` (a
      resistance in kΩ or mΩ, a voltage in mV);
    * the steady temperature rise at full power ``V^2 / (R lambda)`` at least 1 K (else
      no input moves the wrist: a resistance or conductance off by orders of magnitude).

    Raises
    ------
    ParameterError
        Naming both keys and the likely slip.
    """
    amb, t_max = p.environment.ambient_C, p.supply.max_temperature_C
    if t_max < amb + MIN_HEADROOM_K:
        raise ParameterError(
            f"supply.max_temperature_C: {t_max:g} °C must be at least {MIN_HEADROOM_K:g} K "
            f"above environment.ambient_C = {amb:g} °C (T_max is the hottest safe TCA "
            f"temperature, e.g. 150)")
    v, r = p.supply.supply_voltage_V, p.tca.resistance_ohm
    pw = v * v / r
    lo, hi = POWER_RANGE_W
    if not lo <= pw <= hi:
        raise ParameterError(
            f"tca.resistance_ohm / supply.supply_voltage_V: {v:g} V on {r:g} Ω is "
            f"{pw:.3g} W per TCA at full duty, outside {lo:g}..{hi:g} W; check that "
            f"resistance_ohm is in Ω (the paper's TCA: 20) and supply_voltage_V in V (12)")
    rise = pw / p.tca.conductance_W_per_K
    if rise < 1.0:
        raise ParameterError(
            f"tca.conductance_W_per_K: full power ({pw:.3g} W) would heat a TCA by only "
            f"{rise:.3g} K above the ambient; check conductance_W_per_K (W/K; the paper's: "
            f"0.0235) and resistance_ohm")


def loads(text: str, name: str = "custom") -> WristParams:
    """Parse a parameter set from TOML text (see :func:`load`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"not valid TOML: {exc}") from exc
    return from_dict(data, name)


def presets() -> list[str]:
    """Names of the wrist parameter presets shipped with the package.

    ``arm*.toml`` files are arm presets (:mod:`tcawrist.arm_params`), not listed here.
    """
    root = resources.files("tcawrist") / "presets"
    return sorted(p.name[:-5] for p in root.iterdir()
                  if p.name.endswith(".toml") and not p.name.startswith("arm"))


def load(name_or_path: str | Path) -> WristParams:
    """Load a parameter set by preset name or from a TOML file.

    Parameters
    ----------
    name_or_path
        A preset name (see :func:`presets`) or the path of a TOML file.

    Returns
    -------
    WristParams
        The validated, immutable parameter set in SI units.

    Raises
    ------
    ParameterError
        With the offending key and the reason; nothing is partially loaded.
    """
    path = Path(name_or_path)
    if path.suffix != ".toml" and str(name_or_path) in presets():
        text = (resources.files("tcawrist") / "presets" / f"{name_or_path}.toml").read_text()
        return loads(text, str(name_or_path))
    if not path.exists():
        raise ParameterError(
            f"{name_or_path}: no such parameter file or preset (presets: {', '.join(presets())})")
    text = read_text_file(path, "parameter file")
    try:
        p = loads(text, path.stem)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    return _own_name(p, path)


def read_text_file(path: Path, what: str, max_bytes: int = 1 << 20) -> str:
    """The text of a small UTF-8 file, or a :class:`ParameterError` saying what it is instead.

    Folders, binary files (a NUL byte or invalid UTF-8), files larger than ``max_bytes`` and
    unreadable files are refused with a message naming the path and the fix.
    """
    if path.is_dir():
        raise ParameterError(f"{path}: is a folder, not a {what}; give a .toml file")
    try:
        with path.open("rb") as fh:
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read the {what}: {exc.strerror or exc}; check "
                             f"the path and its permissions") from None
    if len(raw) > max_bytes:
        raise ParameterError(f"{path}: more than {max_bytes // 1024} KiB: not a {what}")
    if b"\0" in raw:
        raise ParameterError(f"{path}: is a binary file, not a {what} (TOML text)")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{path}: is not UTF-8 text (byte {exc.start}): not a {what} "
                             f"(TOML text)") from None


def _own_name(p: WristParams, path: Path) -> WristParams:
    """A file that kept a shipped preset's ``name`` but changed a value is named after itself.

    A copied and edited preset would otherwise report the preset's name in every metric
    and plot (``plant twin``) while being another parameter set. A file identical to the
    preset keeps its name; a file that sets any other name keeps that.
    """
    if p.name not in presets() or p.name == path.stem:
        return p
    text = (resources.files("tcawrist") / "presets" / f"{p.name}.toml").read_text()
    if loads(text, p.name) == p:
        return p
    return dataclasses.replace(p, name=path.stem, description=(
        f"edited copy of preset '{p.name}'" + (f": {p.description}" if p.description else "")))


def _fmt(v: Any) -> str:
    if isinstance(v, tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)
    return repr(round(float(v), 12))


def to_toml(p: WristParams) -> str:
    """Write a parameter set back in the file format of :func:`load` (file units)."""
    lines = [f'name = "{p.name}"']
    if p.description:
        lines.append(f"description = {_quote(p.description)}")
    for sec in _SECTIONS:
        obj = getattr(p, sec)
        lines.append(f"\n[{sec}]")
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            s = f.metadata["scale"]
            if isinstance(v, tuple):
                v = tuple(x / s for x in v)
            elif not isinstance(v, int) or isinstance(v, bool):
                v = v / s
            lines.append(f"{f.metadata['toml']} = {_fmt(v)}")
    if p.fan is not None:
        lines.append("\n[fan]")
        for f in dataclasses.fields(p.fan):
            v = getattr(p.fan, f.name)
            if isinstance(v, enum.Enum):
                txt = _quote(v.value)
            elif isinstance(v, tuple):
                txt = _fmt(tuple(x / f.metadata["scale"] for x in v))
            else:
                txt = _fmt(v / f.metadata["scale"])
            lines.append(f"{f.metadata['toml']} = {txt}")
    return "\n".join(lines) + "\n"


def _quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def describe(p: WristParams) -> list[tuple[str, str, str, str]]:
    """Rows (section.key, value in file units, SI value, description) for display."""
    rows = []
    for sec in _SECTIONS:
        obj = getattr(p, sec)
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            s = f.metadata["scale"]
            fv = tuple(x / s for x in v) if isinstance(v, tuple) else (
                v if isinstance(v, int) else v / s)
            rows.append((f"{sec}.{f.metadata['toml']}", _fmt(fv), f"{f.name} = {_fmt(v)}",
                         f.metadata["doc"]))
    if p.fan is not None:
        for f in dataclasses.fields(p.fan):
            v = getattr(p.fan, f.name)
            txt = v.value if isinstance(v, enum.Enum) else _fmt(v)
            rows.append((f"fan.{f.metadata['toml']}", txt, f"{f.name} = {txt}",
                         f.metadata["doc"]))
    return rows
