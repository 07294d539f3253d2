"""Expansion of a sweep spec into cases, each with a stable id.

A case has three faces:

* ``inputs``: a flat dict of JSON scalars (the row's input columns: ``controller``,
  ``load_kg``, ``opt.radius_deg``, ``rel.k.1``, ``sample``, ...);
* ``payload``: what a worker runs, by default the resolved
  :class:`~tcawrist.experiments.scenario.Scenario` (plain frozen data: parameter sets and
  numbers, never a compiled CasADi function; each worker builds its models itself);
* ``id``: the first 16 hex digits of the SHA-256 of the canonical JSON of the payload, so
  that two specs reaching the same scenario share the id, and resuming finds it.

:func:`resolve` is the only place that builds a scenario from inputs (:func:`resolve_arm`
an arm scenario, :class:`~tcawrist.experiments.arm.ArmScenario`, for an arm study).

Random inputs are reproducible from ``study.seed``: each random column has its own
:class:`numpy.random.Generator` seeded by ``SeedSequence([seed, hash(column)])``, so the
draws of one column do not depend on which other columns exist, and adding samples keeps
the draws already made. Sample ``j`` is the same draw for every grid point (every
controller meets the same perturbed plants).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.sweep.spec import ERROR_ALIASES, SpecError, SweepSpec, load_params

__all__ = ["Case", "Study", "canonical", "digest", "case_inputs", "expand", "resolve",
           "resolve_arm", "perturbed_params", "perturbed_arms", "column_rng", "run_scenario",
           "inputs_table", "ID_LENGTH"]

#: Hex digits of a case id (64 bits: a collision among a million cases has odds 3e-8).
ID_LENGTH = 16
#: Inputs that are part of every case, in column order.
_SCALARS = ("model", "plant", "twin", "controller", "trajectory", "load_kg", "tcas_per_side",
            "ambient_C", "wind_factor", "imu_noise_deg", "lead_in_s", "cycles", "duration_s",
            "seed", "dt_s", "method", "start", "guard_model_error")
#: The same for an arm study (the first five before the trajectory options, as above).
_ARM_SCALARS = ("model", "plant", "twin", "controller", "trajectory", "modules", "payload_kg",
                "extra_payload_kg", "ambient_C", "imu_noise_deg", "guard_model_error",
                "lead_in_s", "cycles", "seed", "dt_s")


@dataclass(frozen=True)
class Case:
    """One closed-loop run of a study.

    Attributes
    ----------
    id
        Stable id (hash of the resolved payload).
    index
        Position in the study's order.
    inputs
        Flat input columns of the row.
    payload
        What the runner receives (the resolved scenario, or for a custom resolver
        whatever it returns).
    """

    id: str
    index: int
    inputs: Mapping[str, Any]
    payload: Any = field(compare=False, repr=False)


@dataclass(frozen=True)
class Study:
    """The cases of a spec, de-duplicated by id, in study order.

    Attributes
    ----------
    spec
        The spec.
    cases
        Unique cases.
    duplicates
        Cases dropped because an earlier one resolved to the same scenario.
    """

    spec: SweepSpec
    cases: tuple[Case, ...]
    duplicates: int = 0

    def metadata(self, spec_path: str | Path | None = None) -> dict[str, Any]:
        """Study description stored with the results (the report reads it)."""
        path = spec_path if spec_path is not None else self.spec.path
        return {"spec": "" if path is None else str(path),
                "spec_abs": "" if path is None else str(Path(path).resolve()),
                "name": self.spec.name,
                "inputs": list(self.cases[0].inputs) if self.cases else [],
                "swept": list(self.spec.swept), "cases": len(self.cases)}

    def find(self, prefix: str) -> Case:
        """The case whose id starts with ``prefix``.

        Raises
        ------
        KeyError
            No case, or several, match.
        """
        hits = [c for c in self.cases if c.id.startswith(prefix)]
        if len(hits) != 1:
            what = "no case" if not hits else f"{len(hits)} cases"
            raise KeyError(f"--case {prefix}: {what} of this study match(es) "
                           f"(ids are {ID_LENGTH} hex digits)")
        return hits[0]


# ----------------------------------------------------------------------- identity
def canonical(obj: Any) -> Any:
    """A JSON-ready, order-independent form of plain data (dataclasses, enums, tuples).

    Raises
    ------
    TypeError
        For an object that is not plain data (e.g. a compiled function).
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: canonical(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return canonical(obj.value)
    if isinstance(obj, Mapping):
        return {str(k): canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, list | tuple):
        return [canonical(v) for v in obj]
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, float | np.floating):
        return float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot hash a {type(obj).__name__} into a case id (plain data only)")


def digest(obj: Any) -> str:
    """Case id of plain data: the first :data:`ID_LENGTH` hex digits of its SHA-256."""
    text = json.dumps(canonical(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:ID_LENGTH]


# ----------------------------------------------------------------------- random draws
def column_rng(seed: int, column: str) -> np.random.Generator:
    """The generator of one random column: ``SeedSequence([seed, hash(column)])``.

    ``hash`` is the first 8 bytes of the column name's SHA-256, little-endian; the one
    implementation is :func:`tcawrist.experiments.arm.sweep_rng` (the arm report draws its
    perturbed arms with it, so that an arm sweep can run the same plants).
    """
    from tcawrist.experiments.arm import sweep_rng

    return sweep_rng(seed, column)


def _draws(spec: SweepSpec) -> dict[str, np.ndarray]:
    """Random column -> values for samples ``0..samples-1``."""
    out: dict[str, np.ndarray] = {}
    n = spec.samples
    for col, dist in spec.random:
        out[col] = dist.sample(column_rng(spec.seed, col), (n,))
    for e in spec.errors:
        if e.dist is None:
            continue
        col = f"rel.{e.name}"
        x = e.dist.sample(column_rng(spec.seed, col), (n, *e.shape))
        if e.dist.kind == "lognormal":
            x = x - 1.0  # the distribution is that of the factor 1 + e
        flat = x.reshape(n, -1)  # module-major, as e.columns
        for i, c in enumerate(e.columns):
            out[c] = flat[:, i]
    return out


# ----------------------------------------------------------------------- expansion
def case_inputs(spec: SweepSpec) -> list[dict[str, Any]]:
    """Flat inputs of every case (before de-duplication), in study order.

    Sample-major: all grid points of sample 0, then of sample 1, ... Grid dimensions vary
    in spec order, the last fastest.
    """
    base = spec.base_inputs
    dims: list[tuple[tuple[str, ...], list[tuple[Any, ...]]]] = []
    for col, values in spec.grid:
        dims.append(((col,), [(v,) for v in values]))
    for e in spec.errors:
        if e.values is not None:
            vals = [tuple(v) if e.shape else (v,) for v in e.values]
            dims.append((e.columns, vals))
    draws = _draws(spec)
    opt_cols = [f"opt.{k}" for k, _ in spec.options] + [
        c for c, _ in spec.grid if c.startswith("opt.") and c[4:] not in dict(spec.options)]
    err_cols = [c for e in spec.errors for c in e.columns]
    scalars = _ARM_SCALARS if spec.is_arm else _SCALARS
    out = []
    for j in range(spec.samples):
        for combo in itertools.product(*(vals for _, vals in dims)):
            row: dict[str, Any] = {"sample": j}
            row.update({k: base[k] for k in scalars})
            row.update({f"opt.{k}": v for k, v in spec.options})
            for (cols, _), values in zip(dims, combo, strict=True):
                row.update(dict(zip(cols, values, strict=True)))
            for col, x in draws.items():
                row[col] = float(x[j])
            ordered = {k: row[k] for k in ("sample", *scalars[:5])}
            ordered.update({c: row[c] for c in opt_cols})
            ordered.update({k: row[k] for k in scalars[5:]})
            ordered.update({c: row[c] for c in err_cols})
            out.append(ordered)
    return out


def expand(spec: SweepSpec, resolve_fn: Callable[..., Any] | None = None) -> Study:
    """Resolve every case of ``spec`` and give it its id.

    Parameters
    ----------
    spec
        A validated spec.
    resolve_fn
        ``resolve_fn(inputs, root) -> payload``; default :func:`resolve` (the scenario), or
        :func:`resolve_arm` for an arm study.
        Tests and benchmarks pass their own to exercise the engine without the simulator.

    Returns
    -------
    Study
        The unique cases; duplicates (same payload) are dropped and counted.

    Raises
    ------
    SpecError
        A case cannot be resolved (e.g. a draw gives a parameter out of its range).
    """
    fn = resolve if resolve_fn is None else resolve_fn
    if resolve_fn is None and spec.is_arm:
        fn = functools.partial(resolve_arm, cache={})  # arm files read once per expansion
    cases: list[Case] = []
    seen: set[str] = set()
    dropped = 0
    for inputs in case_inputs(spec):
        try:
            payload = fn(inputs, spec.root)
        except SpecError:
            raise
        except ValueError as exc:
            raise SpecError(f"case {_describe(inputs, spec)}: {exc}") from None
        cid = digest(payload)
        if cid in seen:
            dropped += 1
            continue
        seen.add(cid)
        cases.append(Case(cid, len(cases), inputs, payload))
    return Study(spec, tuple(cases), dropped)


def _describe(inputs: Mapping[str, Any], spec: SweepSpec) -> str:
    swept = [c for c in spec.swept if c in inputs]
    parts = [f"sample {inputs['sample']}"] + [f"{c}={inputs[c]!r}" for c in swept]
    return ", ".join(parts)


# ----------------------------------------------------------------------- resolution
@functools.lru_cache(maxsize=64)
def _base_sets(model: str, plant: str, twin: bool, root: str) -> tuple[Any, Any]:
    m = load_params(model, Path(root))
    p = load_params(plant, Path(root))
    if twin:
        from tcawrist.experiments.scenario import twin_of

        p = twin_of(p)
    return m, p


def _error_target(name: str) -> tuple[str, str, str | None]:
    if name in ERROR_ALIASES:
        return ERROR_ALIASES[name]
    section, _, fname = name.partition(".")
    scale = next((s for sec, f, s in ERROR_ALIASES.values() if (sec, f) == (section, fname)),
                 None)
    return section, fname, scale


def perturbed_params(inputs: Mapping[str, Any], root: Path | None = None) -> tuple[Any, Any]:
    """The controller's model and the plant parameter sets of a case.

    The model is the nominal set (with the case's ambient); the plant is its twin (when
    ``twin``) with the ambient and every relative error applied: a common error ``e``
    multiplies ``section.field`` by ``1 + e``; per-TCA errors multiply the three factors
    of the matching ``twin`` scale. Payload and airflow stay scenario inputs.

    Raises
    ------
    tcawrist.params.ParameterError
        A perturbed value is out of its range.
    """
    root = Path.cwd() if root is None else root
    model, plant = _base_sets(inputs["model"], inputs["plant"], bool(inputs["twin"]),
                              str(root))
    amb = inputs.get("ambient_C")
    if amb is not None and not (isinstance(amb, float) and math.isnan(amb)):
        model = model.replace(environment={"ambient_C": float(amb)})
        plant = plant.replace(environment={"ambient_C": float(amb)})
    per_tca: dict[str, list[float]] = {}
    for col, e in inputs.items():
        if not col.startswith("rel."):
            continue
        name = col[4:]
        if name[-2:] in (".1", ".2", ".3") and _error_target(name[:-2])[2] is not None:
            per_tca.setdefault(name[:-2], [0.0, 0.0, 0.0])[int(name[-1]) - 1] = float(e)
            continue
        section, fname, _ = _error_target(name)
        value = getattr(getattr(plant, section), fname)
        plant = plant.replace(**{section: {fname: value * (1.0 + float(e))}})
    for name, errs in per_tca.items():
        scale = _error_target(name)[2]
        current = getattr(plant.twin, scale)
        plant = plant.replace(twin={scale: tuple(s * (1.0 + x)
                                                 for s, x in zip(current, errs, strict=True))})
    _validate(plant)
    return model, plant


def _validate(p: Any) -> None:
    """Re-run the parameter checks of every section (``replace`` does not)."""
    from tcawrist import params as tp

    for sec in tp._SECTIONS:  # noqa: SLF001 - the section registry
        obj = getattr(p, sec)
        for f in dataclasses.fields(obj):
            check = f.metadata.get("check")
            reason = check(getattr(obj, f.name)) if check else None
            if reason:
                raise tp.ParameterError(f"plant {sec}.{f.name}: {reason}, got "
                                        f"{getattr(obj, f.name)!r}")


def resolve(inputs: Mapping[str, Any], root: Path | None = None) -> Any:
    """The :class:`~tcawrist.experiments.scenario.Scenario` of one case's inputs.

    This is the only function that builds a scenario from sweep inputs.

    Parameters
    ----------
    inputs
        Flat case inputs (see :func:`case_inputs`).
    root
        Folder that relative parameter-file paths are read from.
    """
    from tcawrist.experiments.scenario import ControllerKind, Scenario, Start
    from tcawrist.sim.sensors import ImuModel

    model, plant = perturbed_params(inputs, root)
    options = tuple(sorted((k[4:], float(v)) for k, v in inputs.items()
                           if k.startswith("opt.")))
    count = inputs.get("tcas_per_side")
    duration = inputs.get("duration_s")
    return Scenario(model=model, plant=plant,
                    controller=ControllerKind.parse(inputs["controller"]),
                    trajectory=str(inputs["trajectory"]), trajectory_options=options,
                    load_kg=float(inputs["load_kg"]),
                    tcas_per_side=None if count is None else int(count),
                    wind_factor=float(inputs["wind_factor"]),
                    imu=ImuModel(noise_deg=float(inputs["imu_noise_deg"])),
                    lead_in_s=float(inputs["lead_in_s"]), cycles=float(inputs["cycles"]),
                    duration_s=None if duration is None else float(duration),
                    seed=int(inputs["seed"]), dt_s=float(inputs["dt_s"]),
                    method=str(inputs["method"]), start=Start(inputs["start"]),
                    guard_model_error=float(inputs.get("guard_model_error", 0.0)))


# ----------------------------------------------------------------------- arm studies
def _arm_sets(model: str | None, modules: int | None, plant: str | None, root: Path,
              cache: dict[Any, Any] | None) -> tuple[Any, Any]:
    from tcawrist.sweep.spec import load_arm_set

    key = (model, modules, plant, str(root))
    if cache is not None and key in cache:
        return cache[key]
    m = load_arm_set(model, modules, root)
    out = (m, m if plant is None else load_arm_set(plant, None, root))
    if cache is not None:
        cache[key] = out
    return out


def _with_ambient(arm: Any, ambient_C: float) -> Any:  # noqa: N803
    import dataclasses

    return arm.with_modules([dataclasses.replace(m, wrist=m.wrist.replace(
        environment={"ambient_C": ambient_C})) for m in arm.modules])


def _is_set(v: Any) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def perturbed_arms(inputs: Mapping[str, Any], root: Path | None = None,
                   cache: dict[Any, Any] | None = None) -> tuple[Any, Any]:
    """The controller's arm and the plant's arm of an arm case.

    The model is the arm (with the case's tip payload and ambient); the plant is its arm
    twin (when ``twin``; :func:`tcawrist.experiments.arm.arm_twin`) with every relative
    error applied by :func:`tcawrist.experiments.arm.scale_modules`: a per-module error
    ``rel.<p>.m<i>`` multiplies module ``i``'s ``section.field`` by ``1 + e``; per TCA
    (``rel.<p>.m<i>.<j>``) the three factors of the matching ``twin`` scale; an error
    without a module (``rel.<p>``, ``rel.<p>.<j>``) every module alike. Then the plant gets
    ``extra_payload_kg`` more at the tip. ``cache`` (a dict) keeps the arms read from
    their files for the next call (:func:`expand` passes one per expansion).

    Raises
    ------
    tcawrist.params.ParameterError
        A perturbed value is out of its range.
    """
    from tcawrist.experiments.arm import arm_twin, scale_modules

    root = Path.cwd() if root is None else root
    mod = inputs.get("modules")
    model, plant = _arm_sets(inputs.get("model"), None if mod is None else int(mod),
                             inputs.get("plant"), root, cache)
    pay = inputs.get("payload_kg")
    if _is_set(pay):
        model, plant = model.with_payload(float(pay)), plant.with_payload(float(pay))
    amb = inputs.get("ambient_C")
    if _is_set(amb):
        model, plant = _with_ambient(model, float(amb)), _with_ambient(plant, float(amb))
    if inputs.get("twin", True):
        plant = arm_twin(plant)
    n = plant.n_modules
    factors: list[dict[str, Any]] = [{} for _ in range(n)]
    per_tca: dict[tuple[int | None, str], list[float]] = {}
    for col, e in inputs.items():
        if not col.startswith("rel."):
            continue
        parts = col[4:].split(".")  # <name>[.m<i>][.<j>]; a name may hold a dot
        tca = module = None
        if parts[-1] in ("1", "2", "3"):
            head = parts[:-1][:-1] if _module_part(parts[:-1]) else parts[:-1]
            if _error_target(".".join(head))[2] is not None:
                tca = int(parts.pop()) - 1
        if _module_part(parts):
            module = int(parts.pop()[1:]) - 1
        name = ".".join(parts)
        section, fname, scale = _error_target(name)
        targets = range(n) if module is None else [module]
        if tca is not None:
            per_tca.setdefault((module, str(scale)), [0.0, 0.0, 0.0])[tca] = float(e)
            continue
        for i in targets:
            factors[i][f"{section}.{fname}"] = 1.0 + float(e)
    for (module, scale), errs in per_tca.items():
        for i in range(n) if module is None else [module]:
            factors[i][f"twin.{scale}"] = tuple(1.0 + x for x in errs)
    plant = scale_modules(plant, factors)
    extra = inputs.get("extra_payload_kg")
    if _is_set(extra) and float(extra) > 0:
        plant = plant.with_payload(plant.payload_kg + float(extra))
    return model, plant


def _module_part(parts: list[str]) -> bool:
    """Whether the last of a column's parts is a module, ``m<i>``."""
    return len(parts) > 1 and parts[-1][:1] == "m" and parts[-1][1:].isdigit()


def resolve_arm(inputs: Mapping[str, Any], root: Path | None = None,
                cache: dict[Any, Any] | None = None) -> Any:
    """The :class:`~tcawrist.experiments.arm.ArmScenario` of one arm case's inputs.

    This is the only function that builds an arm scenario from sweep inputs (``cache``:
    see :func:`perturbed_arms`).
    """
    from tcawrist.experiments.arm import ArmController, ArmScenario
    from tcawrist.sim.sensors import ImuModel

    model, plant = perturbed_arms(inputs, root, cache)
    options = tuple(sorted((k[4:], float(v)) for k, v in inputs.items()
                           if k.startswith("opt.")))
    return ArmScenario(model=model, plant=plant,
                       controller=ArmController.parse(str(inputs["controller"])),
                       trajectory=str(inputs["trajectory"]), trajectory_options=options,
                       lead_in_s=float(inputs["lead_in_s"]), cycles=float(inputs["cycles"]),
                       imu=ImuModel(noise_deg=float(inputs["imu_noise_deg"])),
                       seed=int(inputs["seed"]), dt_s=float(inputs["dt_s"]),
                       guard_model_error=float(inputs.get("guard_model_error", 0.0)))


def run_scenario(scenario: Any) -> dict[str, Any]:
    """The default runner: run one scenario (a wrist's or an arm's), return its metrics
    row."""
    return dict(scenario.run().row())


def inputs_table(cases: Sequence[Case]) -> list[dict[str, Any]]:
    """``[{"case_id": ..., **inputs}, ...]`` for display."""
    return [{"case_id": c.id, **c.inputs} for c in cases]
