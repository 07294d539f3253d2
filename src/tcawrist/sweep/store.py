"""Crash-safe, incremental results of a study: Parquet part files compacted into one file.

Layout for ``--out RESULTS.parquet``::

    RESULTS.parquet           the compacted results (written when the study completes)
    RESULTS.parquet.parts/    one part-NNNNNN.parquet per flushed group of rows
    RESULTS.parquet.lock      held (flock) by the one process writing the study

Every file appears atomically: it is written as ``*.tmp``, flushed to disk (fsync) and
renamed with :func:`os.replace`, so a crash at any instant (``kill -9`` included) leaves
complete files and at most a stray ``*.tmp``, removed at the next open. Reading takes the
compacted file, then the parts in order, and keeps the last row of every case id: a case
is in the results exactly once even when a crash hit between writing the compacted file
and deleting the parts, or when a failed case was re-run.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["StoreError", "ResultStore", "read_results", "rows_to_table", "results_metadata",
           "METADATA_KEY"]

#: Key of the study description in the Parquet key-value metadata.
METADATA_KEY = b"tcawrist.sweep"
_PART = re.compile(r"^part-(\d{6,})\.parquet$")


class StoreError(RuntimeError):
    """The results cannot be read or written (message names the file)."""


def rows_to_table(rows: Sequence[Mapping[str, Any]],
                  metadata: Mapping[str, Any] | None = None) -> pa.Table:
    """Rows (dicts) to an Arrow table; columns are the union of the keys in first-seen order.

    A key missing from a row is null there.
    """
    cols: dict[str, None] = {}
    for r in rows:
        for k in r:
            cols.setdefault(k, None)
    arrays = {}
    for k in cols:
        values = [r.get(k) for r in rows]
        try:
            arrays[k] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[k] = pa.array([None if v is None else str(v) for v in values], pa.string())
    table = pa.table(arrays)
    if metadata is not None:
        table = table.replace_schema_metadata({METADATA_KEY: json.dumps(metadata).encode()})
    return table


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_atomic(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        pq.write_table(table, tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def _read(path: Path, columns: list[str] | None = None) -> pa.Table:
    try:
        if columns is not None:
            names = pq.read_schema(path).names
            columns = [c for c in columns if c in names]
        return pq.read_table(path, columns=columns)
    except (OSError, pa.ArrowInvalid) as exc:
        raise StoreError(f"{path}: cannot read: {exc}") from None


def _dedupe(tables: list[pa.Table], order: Sequence[str] | None = None) -> pa.Table:
    """Concatenate, keep the last row of every case id, sort by ``order`` (others after)."""
    tables = [t for t in tables if t.num_rows]
    if not tables:
        return pa.table({"case_id": pa.array([], pa.string())})
    table = pa.concat_tables([t.replace_schema_metadata(None) for t in tables],
                             promote_options="permissive")
    ids = table.column("case_id").to_pylist()
    last = {cid: i for i, cid in enumerate(ids)}
    rank = {cid: i for i, cid in enumerate(order or ())}
    keep = sorted(last, key=lambda c: (rank.get(c, len(rank)), last[c]))
    return table.take(pa.array([last[c] for c in keep], pa.int64()))


def results_metadata(table: pa.Table) -> dict[str, Any]:
    """The study description stored with a results table ({} when absent)."""
    meta = table.schema.metadata or {}
    raw = meta.get(METADATA_KEY)
    return json.loads(raw) if raw else {}


class ResultStore:
    """The results of one study at ``path`` (a ``.parquet`` file) and its parts folder.

    Opening takes an exclusive lock so that two processes never write one study; the lock
    goes with the process (also on ``kill -9``).

    Parameters
    ----------
    path
        The results file, e.g. ``RESULTS.parquet``.
    metadata
        Study description written into every file (spec path, swept columns, ...).

    Raises
    ------
    StoreError
        The folder cannot be written, or another process holds the study.
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.parts_dir = self.path.with_name(self.path.name + ".parts")
        self.metadata = dict(metadata or {})
        self._buffer: list[dict[str, Any]] = []
        self._lock_fh: Any = None
        self._lock()
        self._clean_tmp()
        self._seq = max((int(m.group(1)) for p in self._parts()
                         if (m := _PART.match(p.name))), default=0)

    # ------------------------------------------------------------------ lock
    def _lock(self) -> None:
        import fcntl

        lock = self.path.with_name(self.path.name + ".lock")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fh = open(lock, "a+")  # noqa: SIM115 - held for the store's lifetime
        except OSError as exc:
            raise StoreError(f"{self.path}: cannot write here: {exc}") from None
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise StoreError(f"{self.path}: another process is writing this study "
                             f"(lock {lock.name})") from None
        self._lock_fh = fh

    def close(self) -> None:
        """Flush buffered rows and release the lock (its file goes once compacted)."""
        try:
            self.flush()
        finally:
            if self._lock_fh is not None:
                if not self.parts_dir.exists():
                    with contextlib.suppress(OSError):
                        os.unlink(self._lock_fh.name)
                self._lock_fh.close()
                self._lock_fh = None

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ files
    def _parts(self) -> list[Path]:
        if not self.parts_dir.is_dir():
            return []
        return sorted(p for p in self.parts_dir.iterdir() if _PART.match(p.name))

    def _clean_tmp(self) -> None:
        stray = [self.path.with_name(self.path.name + ".tmp")]
        if self.parts_dir.is_dir():
            stray += list(self.parts_dir.glob("part-*.parquet.tmp"))
        for p in stray:
            with contextlib.suppress(OSError):
                p.unlink()

    def _files(self) -> list[Path]:
        return ([self.path] if self.path.exists() else []) + self._parts()

    # ------------------------------------------------------------------ reading
    def status(self) -> dict[str, str | None]:
        """``case id -> error text`` (None when it succeeded) of every stored case."""
        out: dict[str, str | None] = {}
        for f in self._files():
            t = _read(f, ["case_id", "error"])
            ids = t.column("case_id").to_pylist()
            errs = (t.column("error").to_pylist() if "error" in t.column_names
                    else [None] * len(ids))
            out.update(zip(ids, errs, strict=True))
        for r in self._buffer:
            out[r["case_id"]] = r.get("error")
        return out

    def read(self, order: Sequence[str] | None = None) -> pa.Table:
        """All stored rows, one per case id (the last written), sorted by ``order``."""
        self.flush()
        return _dedupe([_read(f) for f in self._files()], order)

    # ------------------------------------------------------------------ writing
    def add(self, rows: Iterable[Mapping[str, Any]]) -> None:
        """Buffer rows; :meth:`flush` writes them."""
        self._buffer.extend(dict(r) for r in rows)

    @property
    def buffered(self) -> int:
        """Rows not yet on disk."""
        return len(self._buffer)

    def flush(self) -> Path | None:
        """Write the buffered rows as one new part file (atomically); None when empty."""
        if not self._buffer:
            return None
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        self._seq += 1
        path = self.parts_dir / f"part-{self._seq:06d}.parquet"
        _write_atomic(rows_to_table(self._buffer, self.metadata), path)
        self._buffer.clear()
        return path

    def compact(self, order: Sequence[str] | None = None) -> Path:
        """Merge everything into :attr:`path` (atomically), then delete the parts.

        A compacted study without parts is left as it is (not rewritten).
        """
        self.flush()
        if self.path.exists() and not self._parts():
            return self.path
        table = self.read(order)
        if self.metadata:
            table = table.replace_schema_metadata(
                {METADATA_KEY: json.dumps(self.metadata).encode()})
        _write_atomic(table, self.path)
        for p in self._parts():
            with contextlib.suppress(OSError):
                p.unlink()
        with contextlib.suppress(OSError):
            self.parts_dir.rmdir()
        return self.path


def read_results(path: str | Path) -> pa.Table:
    """Rows of a study, compacted or not (read-only; no lock taken).

    Raises
    ------
    StoreError
        Neither the file nor its parts exist, or a file cannot be read.
    """
    path = Path(path)
    parts_dir = path.with_name(path.name + ".parts")
    files = [path] if path.exists() else []
    if parts_dir.is_dir():
        files += sorted(p for p in parts_dir.iterdir() if _PART.match(p.name))
    if not files:
        raise StoreError(f"{path}: no such results (nor {parts_dir.name}/)")
    tables = [_read(f) for f in files]
    meta = next((results_metadata(t) for t in reversed(tables) if results_metadata(t)), {})
    table = _dedupe(tables)
    return table.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()})
