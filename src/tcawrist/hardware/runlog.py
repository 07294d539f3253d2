"""Crash-safe, incremental CSV log of a rig run.

The header is written (and fsync'ed) when the log is opened; every control period appends
one line and flushes it to the OS, and the file is ``os.fsync``'ed about once a second and
on close. A run that dies (exception, power cut, killed process) therefore leaves a file
that is complete up to the last flushed period, with at most one half-written last line,
which :func:`tcawrist.sim.read_log` drops.

Columns: those of :data:`tcawrist.sim.result.COLUMNS` (angles in degrees, W, °C, s), then
:data:`RIG_EXTRA_COLUMNS` (reference, requested powers, controller status, timing, link
health). On the rig the pose columns hold the *measured* pose, the velocity columns are
NaN and the temperature columns hold the host-side thermal estimate of the
:class:`~tcawrist.control.safety.ThermalGuard` (the TCA temperature is not measured).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from tcawrist.sim.result import COLUMNS

__all__ = ["RIG_EXTRA_COLUMNS", "RIG_COLUMNS", "RunLog"]

#: Rig-specific columns after the simulation columns.
RIG_EXTRA_COLUMNS: tuple[str, ...] = (
    "ref_theta_deg", "ref_phi_deg",
    "P1_req_W", "P2_req_W", "P3_req_W",
    "status_code",        # tcawrist.control.loop.STATUS_CODES; -1 = run ended (final row)
    "solve_time_s",       # reported by the controller
    "call_time_s",        # wall time of the controller call
    "period_s",           # wall time since the previous sample (nominal: dt / time_scale)
    "late_s",             # wake-up time minus the period boundary (wall)
    "imu_age_s",          # age of the pose used: device IMU age + host telemetry age
    "faults",             # firmware fault bits of the latest telemetry
    "frames_lost",        # device frames lost so far (sequence gaps)
    "frames_rejected",    # host-side rejected frames so far (CRC, framing, ...)
    "deadline_misses",    # periods missed so far
)
#: All columns of a rig log, in file order.
RIG_COLUMNS: tuple[str, ...] = tuple(name for name, _ in COLUMNS) + RIG_EXTRA_COLUMNS


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    f = float(v)
    return "nan" if math.isnan(f) else f"{f:.10g}"


class RunLog:
    """Append-only CSV writer, one flushed line per period.

    Parameters
    ----------
    path
        Output ``.csv`` file (parent folders are created).
    columns
        Column names in order (default: :data:`RIG_COLUMNS`).
    meta
        Run description, written next to the log as ``<name>.meta.json`` (updated by
        :meth:`update_meta` and on close).
    fsync_interval_s
        Largest wall time between two ``os.fsync`` calls (s).
    """

    def __init__(self, path: str | Path, columns: Sequence[str] = RIG_COLUMNS,
                 meta: Mapping[str, Any] | None = None, fsync_interval_s: float = 1.0) -> None:
        self.path = Path(path)
        if self.path.suffix != ".csv":
            raise ValueError(f"{self.path}: a run log is a .csv file")
        if len(set(columns)) != len(columns) or not columns:
            raise ValueError("RunLog: column names must be unique and non-empty")
        self.columns = tuple(columns)
        self.meta: dict[str, Any] = dict(meta or {})
        self.fsync_interval_s = float(fsync_interval_s)
        self.rows = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("w", newline="")
        self._fh.write(",".join(self.columns) + "\n")
        self._sync()
        self._write_meta()

    @property
    def meta_path(self) -> Path:
        """The sidecar JSON file with :attr:`meta`."""
        return self.path.with_name(self.path.stem + ".meta.json")

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._fh.closed

    def _sync(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._last_sync = time.monotonic()

    def _write_meta(self) -> None:
        tmp = self.meta_path.with_name(self.meta_path.name + ".part")
        tmp.write_text(json.dumps(self.meta, indent=2, default=str) + "\n")
        tmp.replace(self.meta_path)

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one row; missing columns are written as NaN, unknown keys rejected."""
        if self._fh.closed:
            raise ValueError(f"{self.path}: log is closed")
        unknown = set(row) - set(self.columns)
        if unknown:
            raise ValueError(f"RunLog.write: unknown column(s) {', '.join(sorted(unknown))}")
        line = ",".join(_fmt(row.get(c, math.nan)) for c in self.columns)
        self._fh.write(line + "\n")
        self._fh.flush()
        self.rows += 1
        if time.monotonic() - self._last_sync >= self.fsync_interval_s:
            os.fsync(self._fh.fileno())
            self._last_sync = time.monotonic()

    def update_meta(self, **items: Any) -> None:
        """Add to the run description and rewrite the sidecar file."""
        self.meta.update(items)
        self._write_meta()

    def close(self) -> None:
        """Flush, fsync and close (idempotent)."""
        if self._fh.closed:
            return
        self._sync()
        self._fh.close()
        self._write_meta()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
