"""Which model constants an identification fits, and how the estimates go back to a parameter set.

A fitted parameter is a *group* of entries of the model-constant vector ``p``
(:data:`tcawrist.model.lagrangian.CONSTANTS`): ``"c"`` is the thermal force coefficient of all
three TCAs (one common factor on their start values, so a per-TCA spread is kept), ``"c2"``
is that of TCA 2 alone. Positive constants are fitted as the logarithm of a factor on the
start value (``p = p_start exp(theta)``), so they stay positive and the decision variables are
relative (``theta = 0.1`` is +10.5 %). Constants whose start value may be zero (the twin's
joint friction and convection growth) are fitted linearly, ``p = p_start + scale theta``.

:func:`apply` writes the estimates into a :class:`~tcawrist.params.WristParams`, so that
:func:`tcawrist.params.to_toml` saves them in the ordinary parameter-file format: common
factors go into the ``[tca]`` / ``[mass]`` values, per-TCA factors into the ``[twin]``
scale lists.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from tcawrist.model.lagrangian import CONSTANTS
from tcawrist.params import WristParams

__all__ = ["Transform", "ParamSpec", "PARAMETERS", "parse_names", "spec", "p_of_theta",
           "dp_dtheta", "apply", "physical_values", "constant_index"]


class Transform(StrEnum):
    """How a decision variable maps to a model constant."""

    LOG = "log"  #: p = p_start * exp(theta)
    LINEAR = "linear"  #: p = p_start + scale * theta


def _offsets() -> dict[str, int]:
    out, i = {}, 0
    for name, n in CONSTANTS:
        out[name] = i
        i += n
    return out


_OFFSET = _offsets()


def constant_index(name: str, tca: int | None = None) -> int:
    """Index into ``p`` of a model constant (``tca`` = 1..3 for per-TCA constants)."""
    return _OFFSET[name] + (0 if tca is None else tca - 1)


@dataclass(frozen=True)
class ParamSpec:
    """One fittable parameter.

    Attributes
    ----------
    name
        User-facing name (``"k"``, ``"C_th2"``, ``"M"`` ...).
    indices
        Entries of the model-constant vector it sets.
    transform
        :class:`Transform`.
    unit
        SI unit of the (per-TCA) value.
    description
        Human-readable meaning.
    scale
        For linear parameters: the change of the constant per unit of the decision variable.
    """

    name: str
    indices: tuple[int, ...]
    transform: Transform
    unit: str
    description: str
    scale: float = 1.0


_TCA_GROUPS = {
    # name: (constant, unit, description, per-TCA allowed)
    "k": ("k", "N/m", "TCA stiffness", True),
    "b": ("b", "N s/m", "TCA damping", False),  # the parameter file has one damping value
    "c": ("c", "N/K", "TCA thermal force coefficient", True),
    "C_th": ("C_th", "J/K", "TCA thermal mass", True),
    "lam": ("lam", "W/K", "TCA thermal conductance (lambda)", True),
}


def _build() -> dict[str, ParamSpec]:
    out: dict[str, ParamSpec] = {}
    for name, (const, unit, desc, per_tca) in _TCA_GROUPS.items():
        out[name] = ParamSpec(name, tuple(constant_index(const, i) for i in (1, 2, 3)),
                              Transform.LOG, unit, f"{desc}, all three TCAs (common factor)")
        if per_tca:
            for i in (1, 2, 3):
                out[f"{name}{i}"] = ParamSpec(f"{name}{i}", (constant_index(const, i),),
                                              Transform.LOG, unit, f"{desc} of TCA {i}")
    out["M"] = ParamSpec("M", (constant_index("M"),), Transform.LOG, "kg", "end plate mass")
    out["friction"] = ParamSpec("friction", (constant_index("friction"),), Transform.LINEAR,
                                "N m", "twin: Coulomb joint friction torque", 1e-3)
    out["kappa"] = ParamSpec("kappa", (constant_index("kappa"),), Transform.LINEAR, "1/K",
                             "twin: growth of lambda with temperature", 1e-3)
    return out


#: Every fittable parameter by name.
PARAMETERS: dict[str, ParamSpec] = _build()

#: Aliases accepted on the command line.
_ALIASES = {"lambda": "lam", "Cth": "C_th", "C": "C_th", "mass": "M",
            **{f"lambda{i}": f"lam{i}" for i in (1, 2, 3)},
            **{f"Cth{i}": f"C_th{i}" for i in (1, 2, 3)}}


def parse_names(text: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Parse ``"k,b"`` or a list of names into canonical parameter names.

    Raises
    ------
    ValueError
        For an unknown name, a repeated one or overlapping groups (``c`` with ``c2``).
    """
    items = text.split(",") if isinstance(text, str) else list(text)
    names: list[str] = []
    for raw in items:
        item = raw.strip()
        if not item:
            continue
        name = _ALIASES.get(item, item)
        if name not in PARAMETERS:
            raise ValueError(f"unknown parameter {item!r} (known: {', '.join(PARAMETERS)})")
        if name in names:
            raise ValueError(f"parameter {name!r} is listed twice")
        names.append(name)
    used: dict[int, str] = {}
    for name in names:
        for i in PARAMETERS[name].indices:
            if i in used:
                raise ValueError(f"parameters {used[i]!r} and {name!r} overlap: fit either the "
                                 f"common factor or the per-TCA values, not both")
            used[i] = name
    return tuple(names)


def spec(name: str) -> ParamSpec:
    """The :class:`ParamSpec` of a canonical name."""
    return PARAMETERS[name]


def p_of_theta(p_start: np.ndarray, names: tuple[str, ...], theta: np.ndarray) -> np.ndarray:
    """Model constants for decision variables ``theta`` (one per name)."""
    p = np.array(p_start, dtype=float)
    for name, th in zip(names, theta, strict=True):
        s = PARAMETERS[name]
        idx = list(s.indices)
        if s.transform is Transform.LOG:
            p[idx] = p_start[idx] * np.exp(th)
        else:
            p[idx] = p_start[idx] + s.scale * th
    return p


def dp_dtheta(p_start: np.ndarray, names: tuple[str, ...], theta: np.ndarray) -> np.ndarray:
    """``dp/dtheta``, shape ``(len(p), len(names))``."""
    D = np.zeros((p_start.size, len(names)))
    for j, (name, th) in enumerate(zip(names, theta, strict=True)):
        s = PARAMETERS[name]
        idx = list(s.indices)
        D[idx, j] = p_start[idx] * np.exp(th) if s.transform is Transform.LOG else s.scale
    return D


def physical_values(p: np.ndarray, name: str) -> np.ndarray:
    """The (per-TCA) SI values a parameter sets in ``p``."""
    return np.asarray(p)[list(PARAMETERS[name].indices)]


def apply(start: WristParams, names: tuple[str, ...], theta: np.ndarray,
          name: str | None = None, description: str | None = None) -> WristParams:
    """A parameter set with the estimates written in (see the module docstring).

    Parameters
    ----------
    start
        The parameter set the fit started from.
    names, theta
        Fitted parameter names and their decision variables.
    name, description
        Name and description of the new set (default: ``"<start>-fitted"``).
    """
    tca: dict[str, float] = {}
    twin: dict[str, object] = {}
    mass: dict[str, float] = {}
    scales = {"k": ("stiffness_N_per_m", "stiffness_scale"),
              "c": ("thermal_force_N_per_K", "thermal_force_scale"),
              "C_th": ("thermal_mass_J_per_K", "thermal_mass_scale"),
              "lam": ("conductance_W_per_K", "conductance_scale"),
              "b": ("damping_N_s_per_m", "")}
    per_tca_scales: dict[str, list[float]] = {}
    for pname, th in zip(names, theta, strict=True):
        th = float(th)
        if pname in scales:
            field_name = scales[pname][0]
            tca[field_name] = getattr(start.tca, field_name) * float(np.exp(th))
        elif pname[:-1] in scales and pname[-1] in "123":
            group, i = pname[:-1], int(pname[-1]) - 1
            sname = scales[group][1]
            current = per_tca_scales.setdefault(sname, list(getattr(start.twin, sname)))
            current[i] *= float(np.exp(th))
        elif pname == "M":
            mass["plate_mass_kg"] = start.mass.plate_mass_kg * float(np.exp(th))
        elif pname == "friction":
            s = PARAMETERS[pname]
            twin["joint_friction_N_m"] = max(0.0, start.twin.joint_friction_N_m + s.scale * th)
        elif pname == "kappa":
            s = PARAMETERS[pname]
            twin["convection_per_K"] = max(0.0, start.twin.convection_per_K + s.scale * th)
        else:  # pragma: no cover - parse_names guards the names
            raise ValueError(f"unknown parameter {pname!r}")
    for sname, vals in per_tca_scales.items():
        twin[sname] = tuple(vals)
    changes: dict[str, object] = {}
    if tca:
        changes["tca"] = tca
    if twin:
        changes["twin"] = twin
    if mass:
        changes["mass"] = mass
    out = start.replace(**changes)
    return out.replace(name=name or f"{start.name}-fitted",
                       description=description if description is not None else out.description)
