"""Reading a log for identification: what it measured, in bounded memory.

:func:`read_ident_log` reads a ``.csv`` or ``.parquet`` log of the one log schema
(docs/architecture.md) and returns a :class:`~tcawrist.sim.SimResult` whose ``meta`` says
where the pose and the temperatures came from:

* **pose** — ``PoseSource.MEASURED`` (``meas_theta_deg, meas_phi_deg``) wherever the log has
  it, which is what a rig could have seen; ``PoseSource.TRUE`` (``theta_deg, phi_deg``) for
  a log that has only those (``tcawrist simulate``'s open-loop format, or a log made
  elsewhere in that format). ``pose="true"`` asks for the true state of a simulation log
  (an oracle fit, to check the method).
* **temperatures** — the ``T1_C ..`` columns are *measurements* only in a log whose pose is
  in the same columns (an open-loop log in the ``simulate`` format, where they may be NaN
  where unmeasured). In a closed-loop log they are the simulator's true state and are not
  used with the measured pose (``pose="true"`` uses both). The guard's estimates
  ``T1_est_C ..`` are never read. ``meta["temperatures"]`` is ``"measured"`` or
  ``"unmeasured"``, with the reason in ``meta["temperatures_note"]``.

Only the columns the fit needs are read (time, pose, temperatures, powers), in chunks
(pyarrow's streaming CSV reader, Parquet row groups), so a 10⁶-row rig log costs about
70 MB however many other columns it has. ``on_progress(done, total)`` gets the bytes read.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from pathlib import Path

import numpy as np

from tcawrist.sim.result import LogError, SimResult

__all__ = ["PoseSource", "read_ident_log", "MAX_ROWS"]

#: Largest number of rows read (about 0.7 GB of the needed columns); larger logs are an
#: error naming the bound (decimate or cut the log first).
MAX_ROWS = 10_000_000
_CHUNK_BYTES = 8 << 20
_DEG = np.pi / 180


class PoseSource(StrEnum):
    """Which pose a fit uses."""

    AUTO = "auto"  #: measured where the log has it, else the true columns
    MEASURED = "measured"  #: ``meas_theta_deg, meas_phi_deg``
    TRUE = "true"  #: ``theta_deg, phi_deg`` (simulation only)

    @classmethod
    def parse(cls, text: str | PoseSource) -> PoseSource:
        """``"measured"`` -> ``PoseSource.MEASURED``; a one-line error otherwise."""
        try:
            return cls(str(text).strip().lower())
        except ValueError:
            raise ValueError(f"--pose: unknown {text!r}; use one of "
                             f"{', '.join(m.value for m in cls)}") from None


def _header(path: Path) -> list[str]:
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        try:
            return list(pq.ParquetFile(path).schema_arrow.names)
        except Exception as exc:  # pyarrow raises several types
            raise LogError(f"{path}: not a readable Parquet file: {exc}") from None
    try:
        with path.open("rb") as fh:
            head = fh.read(1 << 12)
    except IsADirectoryError:
        raise LogError(f"{path}: is a directory, not a log file") from None
    if not head:
        raise LogError(f"{path}: empty file")
    raw = head.split(b"\n", 1)[0]
    try:
        if b"\x00" in head:
            raise UnicodeDecodeError("utf-8", head, 0, 1, "NUL byte")
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise LogError(f"{path}: binary data, not a CSV log (a text file with a header "
                       f"line of column names)") from None
    import csv

    return [h.strip() for h in next(csv.reader([text.strip()]), [])]


def _choose(header: list[str], pose: PoseSource, path: Path
            ) -> tuple[list[str], PoseSource, bool, str]:
    has_meas = "meas_theta_deg" in header and "meas_phi_deg" in header
    has_true = "theta_deg" in header and "phi_deg" in header
    if pose is PoseSource.AUTO:
        pose = PoseSource.MEASURED if has_meas else PoseSource.TRUE
    if pose is PoseSource.MEASURED and not has_meas:
        raise LogError(f"{path}: --pose measured, but the log has no meas_theta_deg, "
                       f"meas_phi_deg columns; use --pose true (or auto)")
    if pose is PoseSource.TRUE and not has_true:
        what = ("it is a rig log (only the measured pose)" if has_meas else
                "missing column(s) theta_deg, phi_deg")
        raise LogError(f"{path}: --pose true needs the true state theta_deg, phi_deg: {what}")
    pcols = (["meas_theta_deg", "meas_phi_deg"] if pose is PoseSource.MEASURED
             else ["theta_deg", "phi_deg"])
    tcols = [f"T{i}_C" for i in (1, 2, 3)]
    have_T = any(c in header for c in tcols)
    if pose is PoseSource.TRUE and have_T:
        use_T, note = True, ("T1_C..T3_C are used (NaN where not measured)" if not has_meas
                             else "the true temperatures of the simulation are used "
                                  "(--pose true: an oracle fit)")
    elif has_meas and have_T:
        use_T, note = False, ("T1_C..T3_C are the simulator's true state, which a rig could "
                              "not measure; not used with the measured pose (--pose true "
                              "fits the true state)")
    elif any(f"T{i}_est_C" in header for i in (1, 2, 3)):
        use_T, note = False, ("unmeasured: a rig log has no temperature measurement (the "
                              "T*_est_C columns are the guard's estimates and are never fitted)")
    else:
        use_T, note = False, "unmeasured: the log has no temperature columns"
    need = ["t_s", *pcols, "P1_W", "P2_W", "P3_W"]
    missing = [c for c in need if c not in header]
    if missing:
        raise LogError(f"{path}: missing column(s) {', '.join(missing)}")
    cols = need + ([c for c in tcols if c in header] if use_T else [])
    return cols, pose, use_T, note


def read_ident_log(path: str | Path, pose: PoseSource | str = PoseSource.AUTO,
                   on_progress: Callable[[float, float], None] | None = None,
                   max_rows: int = MAX_ROWS) -> SimResult:
    """Read the columns a fit needs from a log, streaming (see the module docstring).

    Parameters
    ----------
    path
        A ``.csv`` or ``.parquet`` log.
    pose
        :class:`PoseSource`.
    on_progress
        Called with ``(bytes read, file size)``.
    max_rows
        Refuse logs with more rows (memory bound, checked while reading).

    Returns
    -------
    SimResult
        Pose (rad), temperatures (°C, NaN where unmeasured), powers (W); velocities NaN.
        ``meta``: ``source``, ``pose_source``, ``temperatures``, ``temperatures_note``.

    Raises
    ------
    LogError
        Missing file or column, unreadable data, NaN in a needed column, time not strictly
        increasing, more than ``max_rows`` rows; one line naming the problem.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a log file")
    if path.suffix not in (".csv", ".parquet"):
        raise LogError(f"{path}: log files end in .csv or .parquet")
    pose = PoseSource.parse(pose)
    header = _header(path)
    cols, pose, use_T, note = _choose(header, pose, path)
    size = float(path.stat().st_size)
    chunks: dict[str, list[np.ndarray]] = {c: [] for c in cols}
    rows = 0
    for batch, done in _batches(path, cols, size):
        rows += batch.num_rows
        if rows > max_rows:
            raise LogError(f"{path}: more than {max_rows:,} rows; cut or decimate the log "
                           f"first (identification needs far fewer samples)")
        for c in cols:
            chunks[c].append(batch.column(c).to_numpy(zero_copy_only=False).astype(float))
        if on_progress is not None:
            on_progress(done, size)
    data = {c: np.concatenate(v) if v else np.zeros(0) for c, v in chunks.items()}
    n = rows
    t = data["t_s"]
    need = [c for c in cols if not c.startswith("T")]
    for c in need:
        bad = ~np.isfinite(data[c])
        if bad.any():
            raise LogError(f"{path}: NaN or non-numeric value in column {c} at data row "
                           f"{int(np.argmax(bad)) + 1}")
    if n >= 2 and np.any(np.diff(t) <= 0):
        row = int(np.argmax(np.diff(t) <= 0)) + 1
        raise LogError(f"{path}: time is not strictly increasing at data row {row + 1} "
                       f"(t = {t[row - 1]:g} s then {t[row]:g} s)")
    x = np.full((n, 7), np.nan)
    pc = cols[1:3]
    x[:, 0] = data[pc[0]] * _DEG
    x[:, 1] = data[pc[1]] * _DEG
    if use_T:
        for i in range(3):
            if f"T{i + 1}_C" in data:
                x[:, 4 + i] = data[f"T{i + 1}_C"]
    u = np.column_stack([data[f"P{i}_W"] for i in (1, 2, 3)])
    measured_T = bool(use_T and np.isfinite(x[:, 4:]).any())
    meta = {"source": str(path), "pose_source": pose.value,
            "rig_log": "deadline_misses" in header,
            "pose_columns": list(pc),
            "temperatures": "measured" if measured_T else "unmeasured",
            "temperatures_note": note if (measured_T or not use_T)
            else "unmeasured: the temperature columns are empty (NaN)"}
    return SimResult(t, x, u, meta)


def _batches(path: Path, cols: list[str], size: float):  # noqa: ANN202 - generator
    """Yield ``(record batch, bytes read so far)`` of the chosen columns."""
    import pyarrow as pa

    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        try:
            pf = pq.ParquetFile(path)
            n_groups = max(1, pf.num_row_groups)
            for i, batch in enumerate(pf.iter_batches(batch_size=65536, columns=cols)):
                yield batch, min(size, size * (i + 1) / n_groups)
        except (pa.ArrowException, OSError) as exc:
            raise LogError(f"{path}: not a readable Parquet file: {exc}") from None
        return
    import pyarrow.csv as pcsv

    types = {c: pa.float64() for c in cols}
    tail = _partial_last_line(path)

    def invalid(row: object) -> str:
        # a run that died while writing leaves one half-written last line: drop only that
        text = getattr(row, "text", None)
        return "skip" if tail is not None and text is not None and text.strip() == tail \
            else "error"

    try:
        reader = pcsv.open_csv(
            path, read_options=pcsv.ReadOptions(block_size=_CHUNK_BYTES),
            parse_options=pcsv.ParseOptions(invalid_row_handler=invalid),
            convert_options=pcsv.ConvertOptions(include_columns=cols, column_types=types,
                                                null_values=["nan", "NaN", ""],
                                                strings_can_be_null=False))
        done = 0.0
        for batch in reader:
            done = min(size, done + _CHUNK_BYTES)
            yield batch, done
    except pa.ArrowInvalid as exc:
        msg = str(exc).splitlines()[0]
        raise LogError(f"{path}: unreadable CSV: {msg}") from None


def _partial_last_line(path: Path) -> str | None:
    """The last line of a file that does not end in a newline (else None)."""
    with path.open("rb") as fh:
        fh.seek(0, 2)
        end = fh.tell()
        fh.seek(max(0, end - 4096))
        tail = fh.read()
    if not tail or tail.endswith(b"\n"):
        return None
    return tail.rsplit(b"\n", 1)[-1].decode("utf-8", "replace").strip()
