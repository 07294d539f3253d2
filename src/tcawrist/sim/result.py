"""Labelled simulation results and their logs (CSV or Parquet): the one log schema.

A log has one row per control instant ``t_k = k dt``: the state at ``t_k`` and the powers
applied from ``t_k`` on. Columns carry their unit; angles are written in degrees (the
user-facing edge) and read back to radians. Each quantity has its own column, so a log
says what it measured (docs/architecture.md, "The log schema"):

* **true state** (simulation only): ``theta_deg, phi_deg, dtheta_deg_s, dphi_deg_s``,
  ``T1_C ...`` — a rig log has none of these columns;
* **measured**: ``meas_theta_deg, meas_phi_deg`` (the IMU; ``meas_theta2_deg`` ... for
  several modules);
* **estimated**: ``T1_est_C ...`` (the host guard's thermal model);
* **commanded**: ``ref_theta_deg, ref_phi_deg``, ``P1_W ...`` (applied powers),
  ``P1_req_W ...`` (requested by the controller), then, only where the plant has fans,
  ``fan1_duty ...`` (applied duties, 0..1) and ``fan1_req_duty ...`` (requested),
  ``status_code``, ``solve_time_s``, ``call_time_s``, then the plant's own columns (rig
  timing and link health).

:func:`read_log` returns the true state where the log has it, else the measured pose
with NaN temperatures and ``meta["pose_source"] = "measured"``: an estimate is never read
as a measurement.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SimResult", "LogError", "COLUMNS", "read_log", "write_columns", "log_columns",
           "fan_columns"]

#: Log columns and their factor from SI (rad, W, °C) to the file unit.
COLUMNS: tuple[tuple[str, float], ...] = (
    ("t_s", 1.0),
    ("theta_deg", 180 / math.pi),
    ("phi_deg", 180 / math.pi),
    ("dtheta_deg_s", 180 / math.pi),
    ("dphi_deg_s", 180 / math.pi),
    ("T1_C", 1.0), ("T2_C", 1.0), ("T3_C", 1.0),
    ("P1_W", 1.0), ("P2_W", 1.0), ("P3_W", 1.0),
)
REQUIRED = ("t_s", "theta_deg", "phi_deg", "P1_W", "P2_W", "P3_W")


def log_columns(n_modules: int = 1, n_channels: int = 3, true_state: bool = True,
                extra: tuple[str, ...] = (), n_fans: int = 0) -> tuple[str, ...]:
    """Column names of a closed-loop log, in file order (see the module docstring).

    ``n_channels`` counts every input channel; the last ``n_fans`` of them are fan duties
    (``fan1_duty ...``, ``fan1_req_duty ...``), the others heaters (``P1_W ...``).
    """
    n_heat = n_channels - n_fans
    cols = ["t_s"]
    if true_state:
        cols += ["theta_deg", "phi_deg", "dtheta_deg_s", "dphi_deg_s"]
        cols += [f"T{i + 1}_C" for i in range(n_heat)]
    for m in range(n_modules):
        sfx = "" if n_modules == 1 else str(m + 1)
        cols += [f"meas_theta{sfx}_deg", f"meas_phi{sfx}_deg"]
    cols += ["ref_theta_deg", "ref_phi_deg"]
    cols += [f"P{i + 1}_W" for i in range(n_heat)]
    cols += [f"P{i + 1}_req_W" for i in range(n_heat)]
    cols += fan_columns(n_fans)
    cols += [f"T{i + 1}_est_C" for i in range(n_heat)]
    cols += ["status_code", "solve_time_s", "call_time_s"]
    return tuple(cols) + tuple(extra)


def fan_columns(n_fans: int, requested: bool = True) -> list[str]:
    """Fan duty columns of a log: applied ``fan1_duty ...``, then ``fan1_req_duty ...``."""
    cols = [f"fan{j + 1}_duty" for j in range(n_fans)]
    if requested:
        cols += [f"fan{j + 1}_req_duty" for j in range(n_fans)]
    return cols


class LogError(ValueError):
    """A log file is unreadable or inconsistent; the message names the problem."""


@dataclass
class SimResult:
    """A time series of states and inputs.

    Attributes
    ----------
    t : ndarray (n,)
        Time (s).
    x : ndarray (n, 7)
        Polar states ``[theta, phi, dtheta, dphi, T1, T2, T3]`` (rad, rad/s, °C).
    u : ndarray (n, 3)
        Powers (W) applied from ``t[k]`` on.
    meta : dict
        Free-form description (parameter set, integrator, ...).
    fan_duty : ndarray (n, n_fans) or None
        Fan duties (0..1) applied from ``t[k]`` on; None without fans.
    fan_speed : ndarray (n, n_fans) or None
        True fan speeds (fraction of full); None without fans or where not known.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    fan_duty: np.ndarray | None = None
    fan_speed: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float)
        self.x = np.asarray(self.x, dtype=float)
        self.u = np.asarray(self.u, dtype=float)
        n = self.t.shape[0]
        if self.x.shape != (n, 7) or self.u.shape != (n, 3):
            raise ValueError(f"inconsistent shapes t{self.t.shape} x{self.x.shape} u{self.u.shape}")
        for name in ("fan_duty", "fan_speed"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=float)
                v = v.reshape(n, -1) if v.ndim == 1 else v
                if v.shape[0] != n:
                    raise ValueError(f"inconsistent shapes t{self.t.shape} {name}{v.shape}")
                setattr(self, name, v)

    @property
    def theta(self) -> np.ndarray:
        """Bending angle (rad)."""
        return self.x[:, 0]

    @property
    def phi(self) -> np.ndarray:
        """Bending direction (rad, in [0, 2 pi))."""
        return self.x[:, 1]

    @property
    def temperatures(self) -> np.ndarray:
        """TCA temperatures (°C), shape (n, 3)."""
        return self.x[:, 4:7]

    def columns(self) -> dict[str, np.ndarray]:
        """The log columns in file units (``fan1_duty ...``, ``fan1_speed ...`` with fans)."""
        data = np.column_stack([self.t, self.x, self.u])
        cols = {name: data[:, i] * f for i, (name, f) in enumerate(COLUMNS)}
        if self.fan_duty is not None:
            for j, name in enumerate(fan_columns(self.fan_duty.shape[1], requested=False)):
                cols[name] = self.fan_duty[:, j]
        if self.fan_speed is not None:
            for j in range(self.fan_speed.shape[1]):
                cols[f"fan{j + 1}_speed"] = self.fan_speed[:, j]
        return cols

    def to_csv(self, path: str | Path) -> Path:
        """Write the log as CSV (atomically: a temporary file renamed into place)."""
        return write_columns(self.columns(), path, fmt="csv")

    def to_parquet(self, path: str | Path) -> Path:
        """Write the log as Parquet, with ``meta`` as key-value metadata."""
        return write_columns(self.columns(), path, self.meta, fmt="parquet")

    def save(self, path: str | Path) -> Path:
        """Write CSV or Parquet by the file's suffix."""
        return write_columns(self.columns(), path, self.meta)


def write_columns(cols: Mapping[str, np.ndarray], path: str | Path,
                  meta: Mapping[str, Any] | None = None, fmt: str | None = None) -> Path:
    """Write named columns as CSV or Parquet (by ``fmt`` or the suffix), atomically.

    The file is written under a temporary name and renamed into place, so a reader never
    sees half a file. Parquet files carry ``meta`` as key-value metadata.
    """
    path = Path(path)
    fmt = fmt or path.suffix.lstrip(".")
    tmp = path.with_name(path.name + ".part")
    if fmt == "csv":
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for row in zip(*cols.values(), strict=True):
                w.writerow([f"{v:.10g}" for v in row])
    elif fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table(dict(cols))
        table = table.replace_schema_metadata({k: str(v) for k, v in (meta or {}).items()})
        pq.write_table(table, tmp)
    else:
        raise ValueError(f"{path}: log files end in .csv or .parquet")
    tmp.replace(path)
    return path


def _from_columns(cols: Mapping[str, np.ndarray], source: str) -> SimResult:
    pose_source = "true"
    if "theta_deg" not in cols and "meas_theta_deg" in cols and "meas_phi_deg" in cols:
        # a log without the true state (a rig run): the pose is what the IMU measured; the
        # temperatures are unmeasured (the T*_est_C columns are estimates, never read here)
        cols = dict(cols)
        cols["theta_deg"], cols["phi_deg"] = cols["meas_theta_deg"], cols["meas_phi_deg"]
        for name in ("dtheta_deg_s", "dphi_deg_s", "T1_C", "T2_C", "T3_C"):
            cols.pop(name, None)
        pose_source = "measured"
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise LogError(f"{source}: missing column(s) {', '.join(missing)}")
    n = len(cols["t_s"])
    full = {}
    for name, f in COLUMNS:
        if name in cols:
            full[name] = np.asarray(cols[name], dtype=float) / f
        else:
            full[name] = np.full(n, np.nan)
    t = full["t_s"]
    bad = ~np.isfinite(np.column_stack([full[c] for c in REQUIRED]))
    if bad.any():
        row = int(np.argmax(bad.any(axis=1)))
        col = REQUIRED[int(np.argmax(bad[row]))]
        raise LogError(f"{source}: NaN or non-numeric value in column {col} at data row {row + 1}")
    if n >= 2 and np.any(np.diff(t) <= 0):
        row = int(np.argmax(np.diff(t) <= 0)) + 1
        raise LogError(f"{source}: time is not strictly increasing at data row {row + 1} "
                       f"(t = {t[row - 1]:g} s then {t[row]:g} s)")
    x = np.column_stack([full[c] for c, _ in COLUMNS[1:8]])
    u = np.column_stack([full[c] for c, _ in COLUMNS[8:]])
    fans = []
    while f"fan{len(fans) + 1}_duty" in cols:
        fans.append(np.asarray(cols[f"fan{len(fans) + 1}_duty"], dtype=float))
    duty = np.column_stack(fans) if fans else None
    if duty is not None and not np.all(np.isfinite(duty) & (duty >= 0) & (duty <= 1)):
        row, col = np.argwhere(~(np.isfinite(duty) & (duty >= 0) & (duty <= 1)))[0]
        raise LogError(f"{source}: fan{col + 1}_duty at data row {row + 1} is "
                       f"{float(duty[row, col]):g}, not a duty in [0, 1]")
    speeds = []
    while f"fan{len(speeds) + 1}_speed" in cols:
        speeds.append(np.asarray(cols[f"fan{len(speeds) + 1}_speed"], dtype=float))
    return SimResult(t, x, u, {"source": source, "pose_source": pose_source}, duty,
                     np.column_stack(speeds) if speeds else None)


def read_log(path: str | Path) -> SimResult:
    """Read a CSV or Parquet log written by :meth:`SimResult.save` (or by a rig run).

    A half-written last line of a CSV (a run that crashed while writing) is dropped; any
    other malformed row is an error naming the row. Missing optional columns (velocities,
    temperatures) are NaN.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(path)
        except Exception as exc:  # pyarrow raises several types
            raise LogError(f"{path}: not a readable Parquet file: {exc}") from exc
        return _from_columns({c: table[c].to_numpy() for c in table.column_names}, str(path))
    with path.open(newline="") as fh:
        text = fh.read()
    lines = text.splitlines()
    if not lines:
        raise LogError(f"{path}: empty file")
    complete_last = text.endswith("\n")
    rows = list(csv.reader(lines))
    header = rows[0]
    body = rows[1:]
    if body and not complete_last and len(body[-1]) != len(header):
        body = body[:-1]  # tolerate a truncated final line
    elif body and not complete_last:
        try:
            [float(v) for v in body[-1]]
        except ValueError:
            body = body[:-1]
    data: dict[str, list[float]] = {h: [] for h in header}
    for i, row in enumerate(body, start=1):
        if len(row) != len(header):
            raise LogError(f"{path}: data row {i} has {len(row)} fields, header has {len(header)}")
        for h, v in zip(header, row, strict=True):
            try:
                data[h].append(float(v))
            except ValueError:
                raise LogError(f"{path}: non-numeric value {v!r} in column {h} at data row "
                               f"{i}") from None
    return _from_columns({h: np.asarray(v) for h, v in data.items()}, str(path))
