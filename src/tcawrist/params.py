"""Parameter sets of a TCA wrist: frozen dataclasses in SI units, loaded from TOML.

A parameter file is user-facing, so its keys carry the unit of the value written in it
(``rest_length_mm = 100``, ``plate_mass_g = 70``); the loader converts every value to SI
once, validates it and returns an immutable :class:`WristParams` whose field names carry
the SI unit (``rest_length_m``). Temperatures are in degrees Celsius everywhere.

Use :func:`load` with a preset name (``"paper"``, ``"twin"``, see :func:`presets`) or a path.
"""

from __future__ import annotations

import dataclasses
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
    "WristParams",
    "load",
    "loads",
    "presets",
    "to_toml",
]


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names the key and the reason."""


# --------------------------------------------------------------------------- checks
def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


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

    ambient_C: float = _p("ambient_C", doc="ambient temperature T_amb")
    gravity_m_per_s2: float = _popt("gravity_m_per_s2", 9.8, check=_non_negative)
    wind_factor: float = _popt("wind_factor", 1.0, check=_positive,
                               doc="airflow multiplier on the conductance lambda")


@dataclass(frozen=True)
class SupplyParams:
    """Power supply and the safe operating range of the TCAs."""

    supply_voltage_V: float = _popt("supply_voltage_V", 12.0, check=_positive)
    max_temperature_C: float = _popt("max_temperature_C", 150.0, check=_positive,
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
    top = {"name", "description", *_SECTIONS}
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
    return WristParams(name=pname, description=desc, **sections)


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
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: cannot read: {exc}") from exc
    try:
        return loads(text, path.stem)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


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
    return rows
