"""Golden regression: short closed loops (PID and both NMPCs) match committed numbers.

The numbers are in tests/golden/closed_loop.json, written by tests/golden/make_closed_loop.py.
The loop is deterministic in simulation (fixed-step RK4, no wall-clock budget), so the
tolerance only absorbs floating-point differences between machines (1e-6 relative), except
for the chattering ``pid-paper``, whose numbers a last-bit change of its start moves by up to
6 % (``make.CHATTERING``, measured by ``python tests/golden/make_closed_loop.py --spread``).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
_spec = importlib.util.spec_from_file_location("make_closed_loop",
                                               GOLDEN / "make_closed_loop.py")
make = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make)  # type: ignore[union-attr]
EXPECTED = json.loads((GOLDEN / "closed_loop.json").read_text())


@pytest.mark.parametrize("kind", make.KINDS)
def test_short_closed_loop_matches_committed_numbers(kind: str) -> None:
    got = make.numbers(kind)
    for key, want in EXPECTED[kind].items():
        rel = make.CHATTERING.get(kind, {}).get(key, 1e-6)
        assert got[key] == pytest.approx(want, rel=rel, abs=1e-9), (kind, key)
