"""Parameter sets of a multi-segment arm: N wrist modules in series, loaded from TOML.

An arm file lists its modules from the base (module 1, fixed to the mount) to the tip::

    name = "arm3"
    mounting = "upright"          # "upright": the tip above the base; "hanging": below it

    [payload]                     # point mass on the tip plate's axis
    mass_g = 0.0
    offset_mm = 0.0

    [[module]]                    # module 1 (base)
    preset = "mini"               # or: file = "my_module.toml" (relative to this file)
    count_per_side = 3            # TCAs in parallel at each attachment point
    base_mass_g = 17.8            # this module's base plate and fittings
    mounted_mass_g = 13.93         # IMU, wiring, connectors on this module's end plate
    tca_mass_g = 0.15             # mass of one TCA (half lumped at each anchor)

Keys carry the unit of the value written in them; the loader converts to SI once and returns
an immutable :class:`ArmParams`. Errors name the key: ``module[2].count_per_side: ...``.
Module *i*'s base plate is bolted to module *i-1*'s end plate, so it rides on it; module 1's
base is the mount and its ``base_mass_g`` only enters :attr:`ArmParams.total_mass_kg`.

Use :func:`load_arm` with a preset name (``"arm3"``, see :func:`arm_presets`) or a path, or
:func:`uniform_arm` for N identical modules.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from tcawrist import params as wrist_params
from tcawrist.params import ParameterError, WristParams

__all__ = [
    "ArmParams",
    "ModuleParams",
    "Mounting",
    "ParameterError",
    "arm_presets",
    "load_arm",
    "loads_arm",
    "uniform_arm",
]

#: Largest number of modules accepted (the symbolic chain grows with N).
MAX_MODULES = 12


class Mounting(StrEnum):
    """How the arm's base is mounted: where gravity points in the base frame."""

    UPRIGHT = "upright"  #: base below, arm pointing up; gravity along -z of the base frame
    HANGING = "hanging"  #: base above, arm pointing down; gravity along +z of the base frame


@dataclass(frozen=True)
class ModuleParams:
    """One module of the arm (SI units).

    Attributes
    ----------
    wrist
        The module's wrist parameter set, with the arm's ``count_per_side`` applied.
    source
        Preset name or file the module was loaded from.
    base_mass_kg
        Mass of the module's base plate and fittings; rides on the previous module's end
        plate (a thin disc of this module's plate radius, at that plate's centre).
    mounted_mass_kg
        Point mass at the centre of the module's end plate (IMU, wiring, connectors).
    tca_mass_kg
        Mass of one TCA; half is lumped at each of its two anchors (radius ``r``).
    """

    wrist: WristParams
    source: str
    base_mass_kg: float = 0.0
    mounted_mass_kg: float = 0.0
    tca_mass_kg: float = 0.0

    @property
    def count_per_side(self) -> int:
        """TCAs mounted in parallel at each attachment point."""
        return self.wrist.tca.count_per_side

    @property
    def moving_mass_kg(self) -> float:
        """Mass that moves with the end plate or the legs (excludes this module's base)."""
        m = self.wrist.mass
        return (m.plate_mass_kg + 3 * m.link_mass_kg + m.payload_kg + self.mounted_mass_kg
                + 1.5 * self.count_per_side * self.tca_mass_kg)

    @property
    def total_mass_kg(self) -> float:
        """Whole module: base, moving parts and all its TCAs."""
        return self.moving_mass_kg + self.base_mass_kg + 1.5 * self.count_per_side * (
            self.tca_mass_kg)


@dataclass(frozen=True)
class ArmParams:
    """A complete, validated arm parameter set (SI units), modules from base to tip."""

    name: str
    modules: tuple[ModuleParams, ...]
    payload_kg: float = 0.0
    payload_offset_m: float = 0.0
    mounting: Mounting = Mounting.UPRIGHT
    description: str = ""

    def __post_init__(self) -> None:
        if not 1 <= len(self.modules) <= MAX_MODULES:
            raise ParameterError(f"module: need 1 to {MAX_MODULES} modules, got "
                                 f"{len(self.modules)}")
        g0 = self.modules[0].wrist.environment.gravity_m_per_s2
        for i, m in enumerate(self.modules, start=1):
            g = m.wrist.environment.gravity_m_per_s2
            if g != g0:
                raise ParameterError(
                    f"module[{i}].environment.gravity_m_per_s2: {g:g} differs from module[1]'s "
                    f"{g0:g}; one arm has one gravity")
        if not (self.payload_kg >= 0 and math.isfinite(self.payload_kg)):
            raise ParameterError(f"payload.mass_g: must be >= 0, got {self.payload_kg * 1e3!r}")
        if not (self.payload_offset_m >= 0 and math.isfinite(self.payload_offset_m)):
            raise ParameterError(
                f"payload.offset_mm: must be >= 0, got {self.payload_offset_m * 1e3!r}")
        object.__setattr__(self, "mounting", Mounting(self.mounting))

    @property
    def n_modules(self) -> int:
        """Number of modules N (2N generalized coordinates, 3N channels)."""
        return len(self.modules)

    @property
    def counts(self) -> tuple[int, ...]:
        """TCAs per side of each module, base to tip."""
        return tuple(m.count_per_side for m in self.modules)

    @property
    def gravity_m_per_s2(self) -> float:
        """Magnitude of gravity."""
        return self.modules[0].wrist.environment.gravity_m_per_s2

    @property
    def gravity_vector(self) -> tuple[float, float, float]:
        """Gravity in the arm's base frame (m/s^2): -z upright, +z hanging."""
        g = self.gravity_m_per_s2
        return (0.0, 0.0, -g if self.mounting is Mounting.UPRIGHT else g)

    @property
    def total_mass_kg(self) -> float:
        """Every module (bases included) plus the payload."""
        return sum(m.total_mass_kg for m in self.modules) + self.payload_kg

    @property
    def straight_length_m(self) -> float:
        """Base-to-tip distance of the straight arm (sum of plate distances)."""
        return sum(m.wrist.geometry.plate_distance_m for m in self.modules)

    def with_counts(self, counts: Sequence[int]) -> ArmParams:
        """A copy with other TCA counts per side (base to tip)."""
        if len(counts) != self.n_modules:
            raise ParameterError(f"count_per_side: need {self.n_modules} counts, got {counts!r}")
        mods = tuple(_with_count(m, int(c), i) for i, (m, c) in
                     enumerate(zip(self.modules, counts, strict=True), start=1))
        return _replace(self, modules=mods)

    def with_payload(self, mass_kg: float, offset_m: float | None = None) -> ArmParams:
        """A copy with another tip payload."""
        off = self.payload_offset_m if offset_m is None else offset_m
        return _replace(self, payload_kg=float(mass_kg), payload_offset_m=float(off))

    def with_mounting(self, mounting: Mounting | str) -> ArmParams:
        """A copy mounted the other way."""
        return _replace(self, mounting=Mounting(mounting))

    def with_modules(self, modules: Sequence[ModuleParams]) -> ArmParams:
        """A copy with other modules (e.g. perturbed wrists)."""
        return _replace(self, modules=tuple(modules))


def _replace(a: ArmParams, **kw: Any) -> ArmParams:
    import dataclasses

    return dataclasses.replace(a, **kw)


def _with_count(m: ModuleParams, count: int, i: int) -> ModuleParams:
    import dataclasses

    if isinstance(count, bool) or not 1 <= count <= 8:
        raise ParameterError(f"module[{i}].count_per_side: must be an integer in [1, 8], "
                             f"got {count!r}")
    return dataclasses.replace(m, wrist=m.wrist.replace(tca={"count_per_side": count}))


# --------------------------------------------------------------------------- loading
_MODULE_KEYS = {"preset", "file", "count_per_side", "base_mass_g", "mounted_mass_g",
                "tca_mass_g"}
_TOP_KEYS = {"name", "description", "mounting", "payload", "module"}
_PAYLOAD_KEYS = {"mass_g", "offset_mm"}


def _number(key: str, raw: Any, scale: float = 1.0) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise ParameterError(f"{key}: expected a number, got {type(raw).__name__} {raw!r}")
    if not math.isfinite(raw):
        raise ParameterError(f"{key}: must be finite, got {raw!r}")
    if raw < 0:
        raise ParameterError(f"{key}: must be >= 0, got {raw!r}")
    return float(raw) * scale


def _module(i: int, table: Any, root: Path | None) -> ModuleParams:
    key = f"module[{i}]"
    if not isinstance(table, Mapping):
        raise ParameterError(f"{key}: expected a table, got {table!r}")
    unknown = sorted(set(table) - _MODULE_KEYS)
    if unknown:
        raise ParameterError(f"{key}.{unknown[0]}: unknown key (known: "
                             f"{', '.join(sorted(_MODULE_KEYS))})")
    has_preset, has_file = "preset" in table, "file" in table
    if has_preset == has_file:
        raise ParameterError(f"{key}.preset: give exactly one of 'preset' or 'file'")
    if has_preset:
        src = table["preset"]
        if not isinstance(src, str) or src not in wrist_params.presets():
            raise ParameterError(f"{key}.preset: no wrist preset {src!r} (presets: "
                                 f"{', '.join(wrist_params.presets())})")
        wrist = wrist_params.load(src)
    else:
        src = table["file"]
        if not isinstance(src, str):
            raise ParameterError(f"{key}.file: expected a path string, got {src!r}")
        path = Path(src)
        if not path.is_absolute() and root is not None:
            path = root / path
        if not path.exists():
            raise ParameterError(f"{key}.file: no such file {str(path)!r}")
        try:
            wrist = wrist_params.load(path)
        except ParameterError as exc:
            raise ParameterError(f"{key}.file: {exc}") from None
        src = str(path)
    count = table.get("count_per_side", wrist.tca.count_per_side)
    if isinstance(count, bool) or not isinstance(count, int):
        raise ParameterError(f"{key}.count_per_side: expected an integer, got {count!r}")
    m = ModuleParams(
        wrist=wrist, source=src,
        base_mass_kg=_number(f"{key}.base_mass_g", table.get("base_mass_g", 0.0), 1e-3),
        mounted_mass_kg=_number(f"{key}.mounted_mass_g", table.get("mounted_mass_g", 0.0),
                                1e-3),
        tca_mass_kg=_number(f"{key}.tca_mass_g", table.get("tca_mass_g", 0.0), 1e-3),
    )
    return _with_count(m, count, i)


def from_dict(data: Mapping[str, Any], name: str = "custom",
              root: Path | None = None) -> ArmParams:
    """Build a validated :class:`ArmParams` from a parsed TOML mapping.

    Parameters
    ----------
    data
        The parsed file.
    name
        Name used when the file has no ``name`` key.
    root
        Directory that relative ``module.file`` paths are resolved against.
    """
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ParameterError(f"{unknown[0]}: unknown key (known: {', '.join(sorted(_TOP_KEYS))})")
    mods = data.get("module")
    if not isinstance(mods, list) or not mods:
        raise ParameterError("module: need at least one [[module]] table")
    if len(mods) > MAX_MODULES:
        raise ParameterError(f"module: at most {MAX_MODULES} modules, got {len(mods)}")
    modules = tuple(_module(i, t, root) for i, t in enumerate(mods, start=1))
    pay = data.get("payload", {})
    if not isinstance(pay, Mapping):
        raise ParameterError(f"payload: expected a table, got {pay!r}")
    bad = sorted(set(pay) - _PAYLOAD_KEYS)
    if bad:
        raise ParameterError(f"payload.{bad[0]}: unknown key (known: "
                             f"{', '.join(sorted(_PAYLOAD_KEYS))})")
    mounting = data.get("mounting", Mounting.UPRIGHT.value)
    try:
        mounting = Mounting(mounting)
    except ValueError:
        raise ParameterError(f"mounting: expected one of {[m.value for m in Mounting]}, "
                             f"got {mounting!r}") from None
    pname, desc = data.get("name", name), data.get("description", "")
    if not isinstance(pname, str) or not isinstance(desc, str):
        raise ParameterError("name/description: expected strings")
    return ArmParams(
        name=pname, description=desc, modules=modules, mounting=mounting,
        payload_kg=_number("payload.mass_g", pay.get("mass_g", 0.0), 1e-3),
        payload_offset_m=_number("payload.offset_mm", pay.get("offset_mm", 0.0), 1e-3),
    )


def loads_arm(text: str, name: str = "custom", root: Path | None = None) -> ArmParams:
    """Parse an arm parameter set from TOML text (see :func:`load_arm`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"not valid TOML: {exc}") from exc
    return from_dict(data, name, root)


def arm_presets() -> list[str]:
    """Names of the arm presets shipped with the package (``presets/arm*.toml``)."""
    root = resources.files("tcawrist") / "presets"
    return sorted(p.name[:-5] for p in root.iterdir()
                  if p.name.startswith("arm") and p.name.endswith(".toml"))


def load_arm(name_or_path: str | Path = "arm3") -> ArmParams:
    """Load an arm parameter set by preset name or from a TOML file.

    Parameters
    ----------
    name_or_path
        An arm preset name (see :func:`arm_presets`; default ``"arm3"``, the paper's
        three-module arm) or the path of a TOML file.

    Raises
    ------
    ParameterError
        With the offending key and the reason.
    """
    path = Path(name_or_path)
    if path.suffix != ".toml" and str(name_or_path) in arm_presets():
        root = resources.files("tcawrist") / "presets"
        text = (root / f"{name_or_path}.toml").read_text()
        return loads_arm(text, str(name_or_path), Path(str(root)))
    if not path.exists():
        raise ParameterError(f"{name_or_path}: no such arm file or preset (presets: "
                             f"{', '.join(arm_presets())})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: cannot read: {exc}") from exc
    try:
        return loads_arm(text, path.stem, path.parent)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def uniform_arm(n_modules: int = 3, module: str | WristParams = "mini",
                counts: Sequence[int] | None = None, payload_kg: float = 0.0,
                payload_offset_m: float = 0.0, mounting: Mounting | str = Mounting.UPRIGHT,
                base_mass_kg: float = 0.0, mounted_mass_kg: float = 0.0,
                tca_mass_kg: float = 0.0, name: str | None = None) -> ArmParams:
    """N identical modules of one wrist parameter set.

    Parameters
    ----------
    n_modules
        N >= 1.
    module
        Wrist preset name or parameter set.
    counts
        TCAs per side, base to tip (default: the module's own count for every module).
    payload_kg, payload_offset_m
        Tip payload and its height above the tip plate.
    mounting
        ``"upright"`` or ``"hanging"``.
    base_mass_kg, mounted_mass_kg, tca_mass_kg
        As in :class:`ModuleParams`, the same for every module.
    name
        Name of the set (default ``uniform<N>``).
    """
    if isinstance(n_modules, bool) or not isinstance(n_modules, int) or not (
            1 <= n_modules <= MAX_MODULES):
        raise ParameterError(f"module: need 1 to {MAX_MODULES} modules, got {n_modules!r}")
    wrist = wrist_params.load(module) if isinstance(module, str) else module
    src = module if isinstance(module, str) else wrist.name
    counts = [wrist.tca.count_per_side] * n_modules if counts is None else list(counts)
    if len(counts) != n_modules:
        raise ParameterError(f"count_per_side: need {n_modules} counts, got {counts!r}")
    for key, v in (("base_mass_g", base_mass_kg), ("mounted_mass_g", mounted_mass_kg),
                   ("tca_mass_g", tca_mass_kg)):
        _number(f"module.{key}", v)
    mods = tuple(_with_count(ModuleParams(wrist, src, base_mass_kg, mounted_mass_kg,
                                          tca_mass_kg), c, i)
                 for i, c in enumerate(counts, start=1))
    return ArmParams(name=name or f"uniform{n_modules}", modules=mods, payload_kg=payload_kg,
                     payload_offset_m=payload_offset_m, mounting=Mounting(mounting))

