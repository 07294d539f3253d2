"""Crash-safe, incremental CSV log of a rig run.

The header is written (and fsync'ed) when the log is opened; every control period appends
one line and flushes it to the OS, and the file is ``os.fsync``'ed about once a second and
on close. A run that dies (exception, power cut, killed process) therefore leaves a file
that is complete up to the last flushed period, with at most one half-written last line,
which :func:`tcawrist.sim.read_log` drops.

Columns: the closed-loop log schema of :func:`tcawrist.sim.result.log_columns` without
the true state (a rig does not know it): measured pose, reference, applied and requested
powers, the guard's temperature *estimate* (``T1_est_C`` ...), controller status, then
:data:`~tcawrist.hardware.rig.RIG_TELEMETRY_COLUMNS` (timing, link health).

A log is never overwritten: opening a path that exists raises :class:`RunLogExistsError`
unless ``overwrite=True``.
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

from tcawrist.hardware.rig import RIG_TELEMETRY_COLUMNS
from tcawrist.sim.result import log_columns

__all__ = ["RIG_COLUMNS", "RunLog", "RunLogExistsError", "rig_columns"]


class RunLogExistsError(FileExistsError):
    """The log file exists already (an earlier run's data is never overwritten)."""


def rig_columns(n_modules: int = 1, n_channels: int = 3,
                telemetry: tuple[str, ...] = RIG_TELEMETRY_COLUMNS,
                n_fans: int = 0) -> tuple[str, ...]:
    """Columns of a rig log of ``n_modules`` poses and ``n_channels`` inputs (the last
    ``n_fans`` of them fan duties), in file order.

    The loop's schema without the true state (:func:`tcawrist.sim.result.log_columns`), with
    the reference per module for several modules (``ref_theta1_deg, ref_phi1_deg, ...``, as
    the loop's rows have it), then the plant's ``telemetry`` columns
    (:attr:`tcawrist.hardware.rig.RigPlant.telemetry_columns`).
    """
    names = log_columns(n_modules, n_channels, False, tuple(telemetry), n_fans)
    if n_modules == 1:
        return names
    refs = {"ref_theta_deg": [f"ref_{q}{m + 1}_deg" for m in range(n_modules)
                              for q in ("theta", "phi")], "ref_phi_deg": []}
    return tuple(c for name in names for c in refs.get(name, [name]))


#: All columns of a rig log (one wrist, three heaters, no fans), in file order.
RIG_COLUMNS: tuple[str, ...] = rig_columns()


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
    overwrite
        Replace an existing file (default: refuse with :class:`RunLogExistsError`).

    The log is a loop observer: :meth:`on_period` appends a row, :meth:`on_end` the final
    row (zero power, ``status_code = -1``) and the run's outcome in the sidecar.
    """

    def __init__(self, path: str | Path, columns: Sequence[str] = RIG_COLUMNS,
                 meta: Mapping[str, Any] | None = None, fsync_interval_s: float = 1.0,
                 overwrite: bool = False) -> None:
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
        try:
            self._fh = self.path.open("w" if overwrite else "x", newline="")
        except FileExistsError:
            raise RunLogExistsError(f"{self.path} exists: an earlier run's log is never "
                                    f"overwritten; choose another --out (or --overwrite)"
                                    ) from None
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

    def on_period(self, row: Mapping[str, Any]) -> None:
        """Loop observer: append the period's row."""
        self.write(row)

    def on_end(self, result: Any) -> None:
        """Loop observer: the final row and the run's outcome."""
        if self._fh.closed:
            return
        cols = result.columns()
        self.write({c: float(v[-1]) for c, v in cols.items() if c in self.columns})
        self.update_meta(stop_reason=result.stop_reason, rows=self.rows,
                         guard_clips=result.guard_clips, fallbacks=result.fallbacks,
                         **result.diagnostics)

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
