"""The results store: atomic part files, one row per case id, crash leftovers, the lock."""

from __future__ import annotations

import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tcawrist.sweep.store import ResultStore, StoreError, read_results, results_metadata


def _rows(ids: list[str], value: float = 1.0, error: str | None = None) -> list[dict]:
    return [{"case_id": i, "x": value, "n": 3, "error": error} for i in ids]


def test_parts_then_compact(tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    with ResultStore(out, {"spec": "s.toml"}) as store:
        store.add(_rows(["a", "b"]))
        assert store.buffered == 2 and not out.exists()
        part = store.flush()
        assert part is not None and part.name == "part-000001.parquet"
        store.add(_rows(["c"], error="ValueError: boom"))
        store.add([{"case_id": "d", "x": None, "error": None, "extra": "s"}])
        store.flush()
        assert store.status() == {"a": None, "b": None, "c": "ValueError: boom", "d": None}
        assert not out.exists()
        partial = read_results(out)  # an unfinished study reads from its parts
        assert partial.num_rows == 4
        store.compact(["d", "c", "b", "a"])
    t = pq.read_table(out)
    assert t.column("case_id").to_pylist() == ["d", "c", "b", "a"]
    assert t.column("extra").to_pylist() == ["s", None, None, None]
    assert results_metadata(t) == {"spec": "s.toml"}
    assert not store.parts_dir.exists() and not out.with_name("r.parquet.lock").exists()


def test_last_row_of_a_case_wins_and_appears_once(tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    with ResultStore(out) as store:
        store.add(_rows(["a", "b"], error="RuntimeError: x"))
        store.flush()
        store.add(_rows(["b"], value=7.0))
        store.flush()
        t = store.read(["a", "b"])
    assert t.column("case_id").to_pylist() == ["a", "b"]
    assert t.column("x").to_pylist() == [1.0, 7.0]
    assert t.column("error").to_pylist() == ["RuntimeError: x", None]


def test_crash_between_compact_and_cleanup_keeps_one_row(tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    with ResultStore(out) as store:
        store.add(_rows(["a", "b"]))
        store.flush()
        store.compact()
        store.add(_rows(["c"]))
        store.flush()
    # a compacted file next to parts that hold the same rows (crash before deleting them)
    parts = tmp_path / "r.parquet.parts"
    pq.write_table(pq.read_table(out), parts / "part-000009.parquet")
    t = read_results(out)
    assert sorted(t.column("case_id").to_pylist()) == ["a", "b", "c"]


def test_stray_tmp_files_are_removed_and_ignored(tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    parts = tmp_path / "r.parquet.parts"
    parts.mkdir()
    (parts / "part-000004.parquet.tmp").write_bytes(b"PAR1 half written")
    (tmp_path / "r.parquet.tmp").write_bytes(b"half")
    with ResultStore(out) as store:
        assert store.status() == {}
        assert not (parts / "part-000004.parquet.tmp").exists()
        assert not (tmp_path / "r.parquet.tmp").exists()
        store.add(_rows(["a"]))
        assert store.flush().name == "part-000001.parquet"


def test_second_writer_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    with ResultStore(out):
        with pytest.raises(StoreError, match="another process is writing"):
            ResultStore(out)
    with ResultStore(out):  # released on close
        pass


def test_types_promote_across_parts(tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    with ResultStore(out) as store:
        store.add([{"case_id": "a", "m": 1, "error": None}])
        store.flush()
        store.add([{"case_id": "b", "m": 2.5, "error": "E"}])
        store.flush()
        store.compact(["a", "b"])
    t = pq.read_table(out)
    assert t.column("m").to_pylist() == [1.0, 2.5]
    assert not math.isnan(t.column("m")[0].as_py())


def test_missing_results(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no such results"):
        read_results(tmp_path / "none.parquet")
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(StoreError, match="cannot read"):
        read_results(bad)
