"""Sweep specifications: a declarative robustness study in one TOML file, validated strictly.

A spec has up to five tables (see docs/sweep.md for the full reference)::

    [study]                 # name, seed of the random draws, number of samples
    [base]                  # the scenario every case starts from (a wrist study)
    [grid]                  # lists of values: their Cartesian product
    [random.<input>]        # distributions of scenario inputs (payload, ambient, airflow, IMU)
    [errors.<parameter>]    # relative errors on plant parameters, common or per TCA

An **arm study** has an ``[arm]`` table instead of ``[base]``: the arm's scenario
(:class:`~tcawrist.experiments.arm.ArmScenario`: arm file or module count, controller, tip
trajectory, payloads, ...); its errors are per module by default (``rel.k.m1``, ...).

:func:`parse_spec` / :func:`load_spec` check everything before anything runs: an unknown
key, a wrong type, a bad distribution bound or an unreadable parameter set raise
:class:`SpecError` whose message starts with the key path (``grid.load_kg[1]: ...``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "SpecError",
    "Distribution",
    "ErrorSpec",
    "SweepSpec",
    "load_spec",
    "parse_spec",
    "CONTROLLERS",
    "TRAJECTORIES",
    "ERROR_ALIASES",
    "SCENARIO_DEFAULTS",
    "ARM_DEFAULTS",
    "ARM_CONTROLLERS",
    "load_arm_set",
]


class SpecError(ValueError):
    """A sweep spec is invalid; the message starts with the key path of the problem."""


#: Controllers a spec names (the values of ``ControllerKind``; aliases are accepted too).
CONTROLLERS: tuple[str, ...] = ("pid-paper", "pid-tuned", "nmpc-paper", "nmpc-ekf",
                                "nmpc-adaptive")
TRAJECTORIES: tuple[str, ...] = ("circle", "square", "star", "steps", "sweep", "bandwidth")

#: Short names of the TCA parameters: (section, SI field, per-TCA scale in ``twin`` or None).
ERROR_ALIASES: dict[str, tuple[str, str, str | None]] = {
    "k": ("tca", "stiffness_N_per_m", "stiffness_scale"),
    "b": ("tca", "damping_N_s_per_m", None),
    "c": ("tca", "thermal_force_N_per_K", "thermal_force_scale"),
    "C_th": ("tca", "thermal_mass_J_per_K", "thermal_mass_scale"),
    "lambda": ("tca", "conductance_W_per_K", "conductance_scale"),
    "R": ("tca", "resistance_ohm", None),
}
_PER_TCA_SCALE = {(s, f): scale for s, f, scale in ERROR_ALIASES.values()}

#: Scenario inputs of ``[base]`` with their defaults (``None``: taken from the parameter set).
SCENARIO_DEFAULTS: dict[str, Any] = {
    "model": "calibrated",
    "plant": None,            # default: the model's parameter set
    "twin": True,             # the plant gets the `twin` preset's unmodelled effects
    "controller": "nmpc-ekf",
    "trajectory": "circle",
    "method": "rk4",          # plant integrator: rk4 or adaptive
    "start": "settled",       # initial plant state: settled or straight
    "load_kg": 0.0,
    "tcas_per_side": None,    # default: 1, or 2 from 150 g of payload
    "duration_s": None,       # default: the trajectory's duration
    "ambient_C": None,        # default: the parameter sets' own ambient
    "wind_factor": 1.0,
    "imu_noise_deg": 0.0,
    "guard_model_error": 0.0,  # the thermal guard stays safe for TCAs this much worse
    "lead_in_s": 30.0,
    "cycles": 1.0,
    "seed": 0,
    "dt_s": 0.1,
}


#: Inputs of an arm study's ``[arm]`` table with their defaults (``None``: from the arm).
ARM_DEFAULTS: dict[str, Any] = {
    "model": None,            # arm preset or file; default arm3, or the arm of `modules`
    "modules": None,          # module count; default: the model's
    "plant": None,            # default: the model's arm
    "twin": True,             # the plant gets the arm twin's effects (experiments.arm.arm_twin)
    "controller": "nmpc",
    "trajectory": "square",
    "payload_kg": None,       # tip payload of model and plant; default: the arm file's
    "extra_payload_kg": 0.0,  # tip payload on the plant only (the controller is not told)
    "ambient_C": None,        # default: the arm's own ambient
    "imu_noise_deg": 0.0,
    "guard_model_error": 0.0,
    "lead_in_s": 20.0,
    "cycles": 1.0,
    "seed": 0,
    "dt_s": 0.1,
}
#: Controllers of an arm study (``ArmController``; ``pid`` is ``pid-paper``).
ARM_CONTROLLERS: tuple[str, ...] = ("pid-paper", "pid-tuned", "nmpc", "nmpc-open-loop", "pid")


# ----------------------------------------------------------------------- value checks
def _finite(v: float) -> str | None:
    return None if math.isfinite(v) else "must be finite"


def _lo(bound: float, strict: bool) -> Any:
    def check(v: float) -> str | None:
        ok = v > bound if strict else v >= bound
        return None if ok else f"must be {'>' if strict else '>='} {bound:g}"
    return check


def _payload(v: float) -> str | None:
    return None if 0.0 <= v <= 1.0 else "must be in [0, 1] kg"


def _model_error(v: float) -> str | None:
    return None if 0.0 <= v < 1.0 else "must be in [0, 1): a relative model error"


def _count(v: int) -> str | None:
    return None if 1 <= v <= 8 else "must be an integer in [1, 8]"


def _ambient(v: float) -> str | None:
    return None if -50.0 <= v <= 80.0 else "must be in [-50, 80] °C"


def _arm_payload(v: float) -> str | None:
    return None if 0.0 <= v <= 0.5 else "must be in [0, 0.5] kg"


def _modules(v: int) -> str | None:
    return None if 1 <= v <= 12 else "must be an integer in [1, 12]"


@dataclass(frozen=True)
class _Field:
    kind: str                      # "str", "float", "int", "bool"
    check: Any = None              # float -> reason or None
    lower: float | None = None     # domain bound used for distribution checks
    strict: bool = False           # lower bound excluded
    upper: float | None = None
    randomizable: bool = False


_FIELDS: dict[str, _Field] = {
    "model": _Field("str"),
    "plant": _Field("str"),
    "twin": _Field("bool"),
    "controller": _Field("str"),
    "trajectory": _Field("str"),
    "load_kg": _Field("float", _payload, 0.0, False, 1.0, True),
    "ambient_C": _Field("float", _ambient, -50.0, False, 80.0, True),
    "wind_factor": _Field("float", _lo(0.0, True), 0.0, True, None, True),
    "imu_noise_deg": _Field("float", _lo(0.0, False), 0.0, False, None, True),
    "method": _Field("str"),
    "start": _Field("str"),
    "tcas_per_side": _Field("int", _count),
    "duration_s": _Field("float", _lo(0.0, True)),
    "lead_in_s": _Field("float", _lo(0.0, False)),
    "cycles": _Field("float", _lo(0.0, True)),
    "seed": _Field("int", _lo(0.0, False)),
    "dt_s": _Field("float", _lo(0.0, True)),
    "guard_model_error": _Field("float", _model_error),
}
_ARM_FIELDS: dict[str, _Field] = {
    "model": _Field("str"),
    "modules": _Field("int", _modules),
    "plant": _Field("str"),
    "twin": _Field("bool"),
    "controller": _Field("str"),
    "trajectory": _Field("str"),
    "payload_kg": _Field("float", _arm_payload, 0.0, False, 0.5, True),
    "extra_payload_kg": _Field("float", _arm_payload, 0.0, False, 0.5, True),
    "ambient_C": _FIELDS["ambient_C"],
    "imu_noise_deg": _FIELDS["imu_noise_deg"],
    "guard_model_error": _FIELDS["guard_model_error"],
    "lead_in_s": _FIELDS["lead_in_s"],
    "cycles": _FIELDS["cycles"],
    "seed": _FIELDS["seed"],
    "dt_s": _FIELDS["dt_s"],
}
_NORMAL_SIGMAS = 4.0  # a normal draw must stay in its domain out to this many std


# ----------------------------------------------------------------------- spec objects
@dataclass(frozen=True)
class Distribution:
    """A univariate distribution, sampled with a :class:`numpy.random.Generator`.

    Attributes
    ----------
    kind
        ``"uniform"`` (``a`` = low, ``b`` = high), ``"normal"`` (``a`` = mean, ``b`` = std)
        or ``"lognormal"`` (``a`` = median > 0, ``b`` = sigma of the log).
    a, b
        Parameters, see ``kind``.
    """

    kind: str
    a: float
    b: float

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Draw an array of ``shape``.

        Draws are sequential: the first ``n`` of ``m > n`` samples are those of ``n``, so
        adding samples to a study keeps the cases it already has.
        """
        if self.kind == "uniform":
            return self.a + (self.b - self.a) * rng.random(shape)
        if self.kind == "normal":
            return self.a + self.b * rng.standard_normal(shape)
        return self.a * np.exp(self.b * rng.standard_normal(shape))

    def support(self) -> tuple[float, float]:
        """Range the draws are checked against (normal: mean ± 4 std)."""
        if self.kind == "uniform":
            return self.a, self.b
        if self.kind == "normal":
            return self.a - _NORMAL_SIGMAS * self.b, self.a + _NORMAL_SIGMAS * self.b
        return 0.0, math.inf


@dataclass(frozen=True)
class ErrorSpec:
    """A relative error on one plant parameter: factor ``1 + e`` (lognormal: the factor).

    Attributes
    ----------
    name
        Name as written in the spec (``k``, ``lambda``, ``mass.plate_mass_kg``, ...).
    section, field
        The :class:`~tcawrist.params.WristParams` section and SI field it multiplies.
    per_tca
        One independent error per TCA, multiplied into ``twin.<scale>``; else one common
        error on ``section.field``.
    values
        Grid values of ``e``, each flattened to :attr:`columns` (a tuple of floats), or
        None.
    dist
        Distribution of ``e`` (lognormal: of the factor ``1 + e``), or None.
    modules
        Arm studies: one error (or three, per TCA) for each of this many modules; 0: one
        for the wrist, or for every module of an arm alike.
    """

    name: str
    section: str
    field: str
    per_tca: bool
    values: tuple[Any, ...] | None = None
    dist: Distribution | None = None
    modules: int = 0

    @property
    def scale_field(self) -> str | None:
        """The per-TCA scale in ``twin`` that this error multiplies (None when common)."""
        return _PER_TCA_SCALE.get((self.section, self.field)) if self.per_tca else None

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of one draw: ``(modules,)`` for an arm's per-module error, then ``(3,)``
        per TCA."""
        return ((self.modules,) if self.modules else ()) + ((3,) if self.per_tca else ())

    @property
    def columns(self) -> tuple[str, ...]:
        """Row columns holding the drawn error(s), module-major: ``rel.k``, ``rel.k.1``
        (TCA 1), ``rel.k.m2`` (module 2), ``rel.k.m2.1``."""
        base = [f"rel.{self.name}"]
        if self.modules:
            base = [f"{base[0]}.m{i}" for i in range(1, self.modules + 1)]
        if self.per_tca:
            return tuple(f"{b}.{j}" for b in base for j in (1, 2, 3))
        return tuple(base)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec.

    Attributes
    ----------
    name, description
        Study name and free text.
    seed
        Seed of every random draw of the study.
    samples
        Number of random draws; each is combined with every grid point.
    base
        Scenario inputs every case starts from (``(key, value)`` pairs; see
        :data:`SCENARIO_DEFAULTS`).
    options
        Base trajectory options ``(key, value)``.
    grid
        Grid dimensions ``(column, values)`` in spec order (options as ``opt.<key>``).
    random
        Random scenario inputs ``(column, Distribution)``.
    errors
        Relative errors on plant parameters.
    root
        Folder that relative parameter-file paths are read from (the spec's folder).
    path
        The spec file, if read from one.
    system
        ``"wrist"`` (a ``[base]`` study) or ``"arm"`` (an ``[arm]`` study).
    n_modules
        Arm studies: the module count of every arm (0 when a grid varies it); 1 for the
        wrist.
    """

    name: str
    description: str
    seed: int
    samples: int
    base: tuple[tuple[str, Any], ...]
    options: tuple[tuple[str, float], ...]
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    random: tuple[tuple[str, Distribution], ...]
    errors: tuple[ErrorSpec, ...]
    root: Path = field(default_factory=Path.cwd)
    path: Path | None = None
    system: str = "wrist"
    n_modules: int = 1

    @property
    def is_arm(self) -> bool:
        """An arm study (an ``[arm]`` table)."""
        return self.system == "arm"

    @property
    def base_inputs(self) -> dict[str, Any]:
        """The base scenario inputs as a dict."""
        return dict(self.base)

    @property
    def n_grid(self) -> int:
        """Number of grid points (1 without a grid)."""
        n = 1
        for _, values in self.grid:
            n *= len(values)
        for e in self.errors:
            if e.values is not None:
                n *= len(e.values)
        return n

    @property
    def n_cases(self) -> int:
        """Number of cases before de-duplication: grid points x samples."""
        return self.n_grid * self.samples

    @property
    def swept(self) -> tuple[str, ...]:
        """Columns that vary between cases."""
        cols = [k for k, _ in self.grid] + [k for k, _ in self.random]
        for e in self.errors:
            cols.extend(e.columns)
        return tuple(cols)


# ----------------------------------------------------------------------- parsing helpers
def _err(path: str, msg: str) -> SpecError:
    return SpecError(f"{path}: {msg}")


def _table(value: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _err(path, f"expected a table, got {type(value).__name__} {value!r}")
    return value


def _unknown(table: Mapping[str, Any], known: Any, path: str) -> None:
    for key in table:
        if key not in known:
            where = f"{path}.{key}" if path else key
            raise _err(where, f"unknown key (known: {', '.join(known)})")


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _err(path, f"expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise _err(path, f"must be finite, got {value!r}")
    return float(value)


def _arm_trajectories() -> tuple[str, ...]:
    from tcawrist.control.arm_references import ARM_TRAJECTORIES

    return tuple(ARM_TRAJECTORIES)


def _value(key: str, value: Any, path: str, controllers: tuple[str, ...],
           arm: bool = False) -> Any:
    """Check one scenario input against its field description (``arm``: an arm study's)."""
    f = (_ARM_FIELDS if arm else _FIELDS)[key]
    if f.kind == "str":
        if not isinstance(value, str) or not value:
            raise _err(path, f"expected a non-empty string, got {value!r}")
        if key == "controller":
            return _arm_controller(value, path) if arm else _controller(value, path,
                                                                         controllers)
        choices = {"trajectory": _arm_trajectories() if arm else TRAJECTORIES,
                   "method": ("rk4", "adaptive"), "start": ("settled", "straight")}.get(key)
        if choices and value not in choices:
            raise _err(path, f"unknown {key} {value!r} (known: {', '.join(choices)})")
        return value
    if f.kind == "bool":
        if not isinstance(value, bool):
            raise _err(path, f"expected true or false, got {value!r}")
        return value
    if f.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise _err(path, f"expected an integer, got {type(value).__name__} {value!r}")
        out: Any = value
    else:
        out = _number(value, path)
    reason = f.check(out) if f.check else None
    if reason:
        raise _err(path, f"{reason}, got {value!r}")
    return out


def _options(table: Any, path: str) -> dict[str, float]:
    out = {}
    for key, value in _table(table, path).items():
        out[key] = _number(value, f"{path}.{key}")
    return out


def _list(value: Any, path: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise _err(path, f"expected a non-empty list of values, got {value!r}")
    return value


def _no_duplicates(values: list[Any], path: str) -> None:
    seen: list[Any] = []
    for i, v in enumerate(values):
        if v in seen:
            raise _err(f"{path}[{i}]", f"duplicate value {v!r}")
        seen.append(v)


_DIST_KEYS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
              "lognormal": ("median", "sigma")}
_DIST_DEFAULTS = {"mean": 0.0, "median": 1.0}


def _distribution(table: Mapping[str, Any], path: str, extra: tuple[str, ...] = ()) -> Distribution:
    kind = table.get("dist")
    if kind not in _DIST_KEYS:
        raise _err(f"{path}.dist", f"expected one of {', '.join(_DIST_KEYS)}, got {kind!r}")
    names = _DIST_KEYS[kind]
    _unknown(table, ("dist", *names, *extra), path)
    vals = []
    for name in names:
        if name not in table:
            if name in _DIST_DEFAULTS:
                vals.append(_DIST_DEFAULTS[name])
                continue
            raise _err(f"{path}.{name}", f"missing key (a {kind} distribution needs "
                                         f"{' and '.join(names)})")
        vals.append(_number(table[name], f"{path}.{name}"))
    a, b = vals
    if kind == "uniform" and not a < b:
        raise _err(f"{path}.high", f"must be > low = {a:g}, got {b:g}")
    if kind == "normal" and not b > 0:
        raise _err(f"{path}.std", f"must be > 0, got {b:g}")
    if kind == "lognormal":
        if not a > 0:
            raise _err(f"{path}.median", f"must be > 0, got {a:g}")
        if not b > 0:
            raise _err(f"{path}.sigma", f"must be > 0, got {b:g}")
    return Distribution(kind, a, b)


def _check_support(dist: Distribution, path: str, lower: float | None, strict: bool,
                   upper: float | None, what: str) -> None:
    """The distribution's draws must stay in the domain ``(lower, upper)``."""
    lo, hi = dist.support()
    key = {"uniform": ("low", "high"), "normal": ("std", "std"),
           "lognormal": ("median", "sigma")}[dist.kind]
    if lower is not None and (lo < lower or (strict and lo <= lower)):
        hint = (f" (mean - {_NORMAL_SIGMAS:g} std = {lo:g}; use a smaller std, or lognormal)"
                if dist.kind == "normal" else f" ({key[0]} = {lo:g})")
        raise _err(f"{path}.{key[0]}", f"draws must keep {what} {'>' if strict else '>='} "
                                        f"{lower:g}{hint}")
    if upper is not None and hi > upper:
        raise _err(f"{path}.{key[1]}", f"draws must keep {what} <= {upper:g} "
                                        f"(largest possible draw {hi:g})")


# ----------------------------------------------------------------------- sections
def _controller_values() -> tuple[str, ...]:
    from tcawrist.experiments.scenario import ALIASES, ControllerKind

    return (*(str(k.value) for k in ControllerKind), *ALIASES)


def _controller(value: str, path: str, controllers: tuple[str, ...]) -> str:
    """The canonical controller name (an alias such as ``nmpc`` becomes its kind)."""
    if value not in controllers:
        raise _err(path, f"unknown controller {value!r} (known: {', '.join(controllers)})")
    from tcawrist.experiments.scenario import ControllerKind

    return str(ControllerKind.parse(value).value)


def _arm_controller(value: str, path: str) -> str:
    """The canonical arm controller name (``pid`` becomes ``pid-paper``)."""
    from tcawrist.experiments.arm import ArmController

    try:
        return str(ArmController.parse(value).value)
    except ValueError:
        raise _err(path, f"unknown arm controller {value!r} (known: "
                         f"{', '.join(ARM_CONTROLLERS)})") from None


def _param_targets() -> dict[str, tuple[str, str]]:
    """``section.field`` -> (section, field) for every float plant parameter."""
    import dataclasses

    from tcawrist import params as tp

    out = {}
    for sec, cls in tp._SECTIONS.items():  # noqa: SLF001 - the section registry
        for f in dataclasses.fields(cls):
            if f.metadata.get("kind") is float and f.name != "ambient_C":
                out[f"{sec}.{f.name}"] = (sec, f.name)
    return out


def _shaped(v: Any, shape: tuple[int, ...], axes: tuple[str, ...], path: str
            ) -> tuple[float, ...]:
    """A nested list of relative errors of ``shape`` (one per ``axes[i]``: ``module``,
    ``TCA``), flattened; each error > -1."""
    if not shape:
        e = _number(v, path)
        if e <= -1:
            raise _err(path, f"a relative error must be > -1 (factor 1 + e > 0), got {v!r}")
        return (e,)
    if not isinstance(v, list) or len(v) != shape[0]:
        inner = f" of {shape[1]} (per {axes[1]})" if len(shape) > 1 else ""
        what = (f"{shape[0]} lists{inner}, one per {axes[0]}" if inner else
                f"{shape[0]} relative errors (one per {axes[0]})")
        raise _err(path, f"expected {what}, got {v!r}")
    out: list[float] = []
    for x in v:
        out.extend(_shaped(x, shape[1:], axes[1:], path))
    return tuple(out)


def _error_spec(name: str, table: Any, path: str, arm_modules: int | None = None) -> ErrorSpec:
    """One ``[errors.<name>]`` table; ``arm_modules``: an arm study's module count (0 when
    it varies), None for a wrist study."""
    table = _table(table, path)
    targets = _param_targets()
    if name in ERROR_ALIASES:
        section, fname, _ = ERROR_ALIASES[name]
    elif name in targets:
        section, fname = targets[name]
    else:
        hint = (" (ambient is absolute: use [random.ambient_C] or grid.ambient_C)"
                if name == "environment.ambient_C" else "")
        raise _err(path, f"unknown plant parameter{hint}; known: "
                         f"{', '.join(ERROR_ALIASES)} or section.field of a number in "
                         f"the parameter set (e.g. mass.plate_mass_kg)")
    per_tca = table.get("per_tca", False)
    if not isinstance(per_tca, bool):
        raise _err(f"{path}.per_tca", f"expected true or false, got {per_tca!r}")
    if per_tca and _PER_TCA_SCALE.get((section, fname)) is None:
        scaled = [a for a, (_, _, s) in ERROR_ALIASES.items() if s]
        raise _err(f"{path}.per_tca", f"{section}.{fname} has no per-TCA scale (per TCA: "
                                       f"{', '.join(scaled)})")
    flags: tuple[str, ...] = ("per_tca",)
    modules = 0
    if arm_modules is not None:
        flags = ("per_tca", "per_module")
        per_module = table.get("per_module", True)
        if not isinstance(per_module, bool):
            raise _err(f"{path}.per_module", f"expected true or false, got {per_module!r}")
        if per_module and arm_modules == 0:
            raise _err(f"{path}.per_module", "the arms of this study have different module "
                                             "counts: per-module errors need one count (set "
                                             "per_module = false, or run one study per count)")
        modules = arm_modules if per_module else 0
    elif "per_module" in table:
        raise _err(f"{path}.per_module", "only in an arm study (an [arm] table)")
    if "values" in table:
        _unknown(table, ("values", *flags), path)
        raw = _list(table["values"], f"{path}.values")
        shape = ErrorSpec(name, section, fname, per_tca, modules=modules).shape
        axes = (("module",) if modules else ()) + (("TCA",) if per_tca else ())
        values: list[Any] = []
        for i, v in enumerate(raw):
            flat = _shaped(v, shape, axes, f"{path}.values[{i}]")
            values.append(flat if shape else flat[0])
        _no_duplicates(values, f"{path}.values")
        return ErrorSpec(name, section, fname, per_tca, values=tuple(values), modules=modules)
    if "dist" not in table:
        raise _err(path, "expected either values = [...] (grid) or dist = uniform, normal "
                         "or lognormal")
    dist = _distribution(table, path, extra=flags)
    if dist.kind != "lognormal":
        _check_support(dist, path, -1.0, True, None, "the factor 1 + e above 0, i.e. e")
    return ErrorSpec(name, section, fname, per_tca, dist=dist, modules=modules)


def parse_spec(text: str, root: Path | None = None, path: Path | None = None) -> SweepSpec:
    """Parse and validate a sweep spec from TOML text.

    Parameters
    ----------
    text
        The spec (TOML).
    root
        Folder that relative parameter-file paths are read from (default: the current one).
    path
        The file the text came from, recorded in the spec and the results.

    Returns
    -------
    SweepSpec

    Raises
    ------
    SpecError
        The first problem found, starting with its key path.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"not valid TOML: {exc}") from None
    root = Path.cwd() if root is None else root
    _unknown(data, ("study", "base", "arm", "grid", "random", "errors"), "")
    if "arm" in data and "base" in data:
        raise _err("arm", "an arm study has an [arm] table instead of [base]; give one of "
                          "them")
    arm = "arm" in data
    controllers = ARM_CONTROLLERS if arm else _controller_values()

    study = _table(data.get("study", {}), "study")
    _unknown(study, ("name", "description", "seed", "samples"), "study")
    name = study.get("name", path.stem if path else "study")
    desc = study.get("description", "")
    for key, v in (("name", name), ("description", desc)):
        if not isinstance(v, str):
            raise _err(f"study.{key}", f"expected a string, got {v!r}")
    seed = study.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err("study.seed", f"expected an integer >= 0, got {seed!r}")
    samples = study.get("samples", 1)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise _err("study.samples", f"expected an integer >= 1, got {samples!r}")

    table = "arm" if arm else "base"
    fields = _ARM_FIELDS if arm else _FIELDS
    defaults = ARM_DEFAULTS if arm else SCENARIO_DEFAULTS
    base_t = _table(data.get(table, {}), table)
    _unknown(base_t, (*defaults, "trajectory_options"), table)
    base = dict(defaults)
    for key, v in base_t.items():
        if key != "trajectory_options":
            base[key] = _value(key, v, f"{table}.{key}", controllers, arm)
    if not arm and base["plant"] is None:
        base["plant"] = base["model"]
    options = _options(base_t.get("trajectory_options", {}), f"{table}.trajectory_options")

    grid: list[tuple[str, tuple[Any, ...]]] = []
    grid_t = _table(data.get("grid", {}), "grid")
    _unknown(grid_t, (*fields, "trajectory_options"), "grid")
    for key, raw in grid_t.items():
        if key == "trajectory_options":
            for okey, oraw in _table(raw, "grid.trajectory_options").items():
                op = f"grid.trajectory_options.{okey}"
                vals = [_number(v, f"{op}[{i}]") for i, v in enumerate(_list(oraw, op))]
                _no_duplicates(vals, op)
                grid.append((f"opt.{okey}", tuple(vals)))
            continue
        vals = [_value(key, v, f"grid.{key}[{i}]", controllers, arm)
                for i, v in enumerate(_list(raw, f"grid.{key}"))]
        _no_duplicates(vals, f"grid.{key}")
        grid.append((key, tuple(vals)))

    random: list[tuple[str, Distribution]] = []
    rand_t = _table(data.get("random", {}), "random")
    rand_keys = [k for k, f in fields.items() if f.randomizable]
    _unknown(rand_t, rand_keys, "random")
    for key, raw in rand_t.items():
        rp = f"random.{key}"
        if key in grid_t:
            raise _err(rp, f"also in grid.{key}: give an input either a grid or a distribution")
        f = fields[key]
        dist = _distribution(_table(raw, rp), rp)
        _check_support(dist, rp, f.lower, f.strict, f.upper, key)
        random.append((key, dist))

    n_modules = 1
    if arm:
        if base["model"] is None and base["modules"] is None and not (
                {"model", "modules"} & set(grid_t)):
            base["model"] = "arm3"
        n_modules = _arm_module_count(base, dict(grid), root)
        if base["modules"] is None and "modules" not in grid_t and n_modules:
            base["modules"] = n_modules
    errors = tuple(_error_spec(k, v, f"errors.{k}", n_modules if arm else None)
                   for k, v in _table(data.get("errors", {}), "errors").items())
    targets = [(e.section, e.field, e.per_tca) for e in errors]
    for i, t in enumerate(targets):
        if t in targets[:i]:
            raise _err(f"errors.{errors[i].name}", f"{t[0]}.{t[1]} already has an error "
                                                   f"{'per TCA' if t[2] else 'in common'}")

    has_random = bool(random) or any(e.dist is not None for e in errors)
    if samples > 1 and not has_random:
        raise _err("study.samples", f"{samples} samples but nothing is random (add a "
                                    f"[random.<input>] or an [errors.<parameter>] "
                                    f"distribution, or use a grid)")
    spec = SweepSpec(name=name, description=desc, seed=seed, samples=samples,
                     base=tuple(base.items()), options=tuple(options.items()),
                     grid=tuple(grid), random=tuple(random), errors=errors, root=root,
                     path=path, system="arm" if arm else "wrist", n_modules=n_modules)
    if arm:
        _check_arm_references(spec)
        return spec
    _check_references(spec)
    _check_parameter_sets(spec)
    return spec


def _arm_combinations(base: Mapping[str, Any], grid: Mapping[str, tuple[Any, ...]]
                      ) -> list[tuple[tuple[str, Any], ...]]:
    """Every (model, modules, plant) of an arm study with the key path it came from."""
    from itertools import product

    dims = []
    for key in ("model", "modules", "plant"):
        where = f"grid.{key}" if key in grid else f"arm.{key}"
        dims.append([(where, v) for v in grid.get(key, (base[key],))])
    return [tuple(c) for c in product(*dims)]


def _arm_module_count(base: Mapping[str, Any], grid: Mapping[str, tuple[Any, ...]],
                      root: Path) -> int:
    """Load every arm of an arm study; their module count (0 when a grid varies it).

    Raises
    ------
    SpecError
        An arm that cannot be read, or a model, module count and plant that disagree.
    """
    from tcawrist import params as tp

    counts: set[int] = set()
    for (mw, model), (nw, modules), (pw, plant) in _arm_combinations(base, grid):
        try:
            a = load_arm_set(model, modules if model is None else None, root)
        except (tp.ParameterError, ValueError) as exc:
            raise _err(mw if model is not None else nw, str(exc)) from None
        if modules is not None and a.n_modules != modules:
            raise _err(nw, f"the arm {model} has {a.n_modules} modules, modules = {modules}")
        if plant is not None:
            try:
                b = load_arm_set(plant, None, root)
            except (tp.ParameterError, ValueError) as exc:
                raise _err(pw, str(exc)) from None
            if b.n_modules != a.n_modules:
                raise _err(pw, f"the plant {plant} has {b.n_modules} modules, the model "
                               f"{a.name} {a.n_modules}")
        counts.add(a.n_modules)
    if len(counts) > 1 and "modules" not in grid:
        raise _err("grid.model", f"the arms have {' and '.join(map(str, sorted(counts)))} "
                                 f"modules; one study has one module count unless it grids "
                                 f"modules = [...] (the default arm of each count)")
    return counts.pop() if len(counts) == 1 else 0


def _check_arm_references(spec: SweepSpec) -> None:
    """Every (trajectory, options) of an arm study builds, and its tip path is inside the
    inverse kinematics' reach of every arm."""
    from itertools import product

    import numpy as np

    from tcawrist.control.arm_references import make_arm_reference

    base, grid = spec.base_inputs, dict(spec.grid)
    trajs = grid.get("trajectory", (base["trajectory"],))
    opt_dims = [(k[4:], v) for k, v in spec.grid if k.startswith("opt.")]
    where = "grid.trajectory_options" if opt_dims else "arm.trajectory_options"
    arms = {(m, n): load_arm_set(m, n, spec.root)
            for (_, m), (_, n), _ in _arm_combinations(base, grid)}
    for traj in trajs:
        for combo in product(*(v for _, v in opt_dims)) if opt_dims else [()]:
            opts = dict(spec.options)
            opts.update({k: val for (k, _), val in zip(opt_dims, combo, strict=True)})
            for a in arms.values():
                try:
                    ref = make_arm_reference(traj, a, **opts)
                    ref.ik.solve(ref.path.xy(np.linspace(0.0, ref.path.duration, 400)))
                except (ValueError, TypeError) as exc:
                    raise _err(where, f"trajectory {traj!r} on {a.name}: {exc}") from None


def load_arm_set(model: str | None, modules: int | None, root: Path) -> Any:
    """The arm of an arm study: a preset or a file relative to ``root``, or without
    ``model`` the default arm of ``modules`` (:func:`tcawrist.experiments.arm.default_arm`;
    ``arm3`` when neither is given).

    Module files named by the arm file keep their path relative to ``root`` (so that a
    case's id does not depend on where the study folder lies).

    Raises
    ------
    tcawrist.params.ParameterError
        Unknown preset, missing file or invalid content.
    ValueError
        The arm's module count differs from ``modules``.
    """
    import dataclasses

    from tcawrist.arm_params import arm_presets, load_arm
    from tcawrist.experiments.arm import default_arm

    if model is None:
        return default_arm(3 if modules is None else int(modules))
    path = Path(model)
    if model in arm_presets() and path.suffix != ".toml":
        a = load_arm(model)
    else:
        a = load_arm(path if path.is_absolute() else root / path)
        mods = []
        for m in a.modules:
            src = Path(m.source)
            if src.is_absolute():
                try:
                    src = src.resolve().relative_to(Path(root).resolve())
                except ValueError:
                    pass
            mods.append(dataclasses.replace(m, source=str(src)))
        a = a.with_modules(mods)
    if modules is not None and a.n_modules != modules:
        raise ValueError(f"{model} has {a.n_modules} modules, modules = {modules}")
    return a


def _check_references(spec: SweepSpec) -> None:
    """Every (trajectory, options) combination must build (strict options)."""
    from itertools import product

    from tcawrist.control.references import make_reference

    grid = dict(spec.grid)
    trajs = grid.get("trajectory", (spec.base_inputs["trajectory"],))
    opt_dims = [(k[4:], v) for k, v in spec.grid if k.startswith("opt.")]
    for traj in trajs:
        for combo in product(*(v for _, v in opt_dims)) if opt_dims else [()]:
            opts = dict(spec.options)
            opts.update({k: val for (k, _), val in zip(opt_dims, combo, strict=True)})
            try:
                make_reference(traj, **opts)
            except (ValueError, TypeError) as exc:
                where = "grid.trajectory_options" if opt_dims else "base.trajectory_options"
                raise _err(where, f"trajectory {traj!r}: {exc}") from None


def _check_parameter_sets(spec: SweepSpec) -> None:
    """Every parameter set named in the spec must load."""
    from tcawrist import params as tp

    grid = dict(spec.grid)
    for key in ("model", "plant"):
        names = grid.get(key, (spec.base_inputs[key],))
        where = f"grid.{key}" if key in grid else f"base.{key}"
        for name in names:
            try:
                load_params(name, spec.root)
            except tp.ParameterError as exc:
                raise _err(where, str(exc)) from None


def load_params(name: str, root: Path) -> Any:
    """A parameter set by preset name or by a path relative to ``root``.

    Raises
    ------
    tcawrist.params.ParameterError
        Unknown preset, missing file or invalid content.
    """
    from tcawrist import params as tp

    if name in tp.presets() and not name.endswith(".toml"):
        return tp.load(name)
    path = Path(name)
    return tp.load(path if path.is_absolute() else root / path)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file (see :func:`parse_spec`).

    Raises
    ------
    SpecError
        Unreadable file or invalid spec; the message starts with the file name.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read: {exc}") from None
    try:
        return parse_spec(text, root=path.resolve().parent, path=path)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None
