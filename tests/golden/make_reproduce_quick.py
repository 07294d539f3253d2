"""Regenerate tests/golden/reproduce_quick.json: the numbers of `tcawrist reproduce --quick`.

    python tests/golden/make_reproduce_quick.py            # runs the quick reproduction
    python tests/golden/make_reproduce_quick.py RESULTS    # from an existing results.json

Run it only when a change of the numbers is intended, and say why in the commit.

Every number of ``results.json`` is kept (the provenance map, timings and the run's settings
left out), each with a tolerance class (:func:`tolerance_class`); the classes and their
reasons are in :data:`TOLERANCES` and are written into the JSON. The test is
``tests/experiments/test_reproduce.py::test_quick_numbers_match_the_golden_file``.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "reproduce_quick.json"

#: tolerance classes: ``|ours - golden| <= abs + rel * |golden|``
TOLERANCES: dict[str, dict[str, Any]] = {
    "exact-lp": {"rel": 1e-6, "abs": 1e-9, "why":
                 "linear programmes, bisections of them and open-loop RK4 runs: deterministic; "
                 "only floating-point reordering can move them"},
    "nmpc": {"rel": 1e-3, "abs": 1e-4, "why":
             "NMPC closed loops: deterministic (iteration cap, no wall clock); a 1e-14 change "
             "of the initial state moved them by 1e-13, the tolerance leaves room for another "
             "BLAS or CPU"},
    "pid": {"rel": 0.35, "abs": 0.05, "why":
            "PID closed loops chatter between 0 and P_max (48 W/mm of gain against 7.2 W): a "
            "1e-14 change of the initial state moved their metrics by up to 25 %, so only "
            "their size is pinned"},
    "improvement": {"rel": 0.0, "abs": 15.0, "why":
                    "NMPC-over-PID improvements (percentage points) inherit the PID's spread"},
    "temperature": {"rel": 0.0, "abs": 3.0, "why": "largest true temperature of a PID run (°C)"},
    "bandwidth": {"rel": 0.3, "abs": 0.0, "why":
                  "a closed-loop bisection with a 25 % bracket: one flipped trial moves it by "
                  "one bracket"},
    "count": {"rel": 0.5, "abs": 3.0, "why":
              "guard clips and fallbacks of a closed loop (PID runs sit on the guard)"},
}

_SKIP_PREFIX = ("provenance", "task_wall_s", "presets", "wall_time_s", "jobs", "format",
                "quick", "seed")


def _controller(path: str, results: dict[str, Any]) -> str | None:
    """The reproduction's controller label behind a path (None: not a closed loop)."""
    parts = path.split("/")
    if parts[0] == "tracking" and len(parts) >= 3:
        return results["tracking"][parts[1]][parts[2]]["key"]["controller"]
    if parts[0].startswith("bandwidth_"):
        return parts[1].rsplit("_", 1)[-1] if parts[0] == "bandwidth_runs" else \
            parts[0].rsplit("_", 1)[-1]
    if parts[0] == "workspace":
        return "nmpc"
    return None


def tolerance_class(path: str, results: dict[str, Any]) -> str:
    """The tolerance class of one results.json path (see :data:`TOLERANCES`)."""
    leaf = path.rsplit("/", 1)[-1]
    ctrl = _controller(path, results)
    if leaf in ("fallbacks", "guard_clips", "events", "not_ok_steps"):
        return "count"
    if path.startswith(("improvement_", "mini/improvement_")):
        return "improvement"
    if path.startswith("bandwidth") or path == "mini/bandwidth_Hz":
        return "bandwidth" if (ctrl == "pid" or path.startswith("bandwidth_runs")
                               or "mini" in path) else "nmpc"
    if ctrl == "pid":
        return "temperature" if leaf == "T_max" else "pid"
    if ctrl is not None:
        return "nmpc"
    return "exact-lp"


def numbers(results: dict[str, Any]) -> dict[str, list[Any]]:
    """``{path: [value, tolerance class]}`` for every number of a results.json."""
    from tcawrist.experiments.provenance import flatten

    out: dict[str, list[Any]] = {}
    for path, value in flatten(results).items():
        if (path.startswith(_SKIP_PREFIX) or "solve_ms" in path or "/key/" in path
                or isinstance(value, str)):
            continue
        if path.startswith("bandwidth_runs"):  # the trials: their count is pinned, not each
            if path.endswith("/trials"):
                out[path + "/count"] = [len(value), "count"]
            continue
        out[path] = [value, tolerance_class(path, results)]
    return out


def run_quick() -> dict[str, Any]:
    """Run `tcawrist reproduce --quick --jobs 2` in a temporary folder; its results.json."""
    from typer.testing import CliRunner

    from tcawrist.cli.main import app

    with tempfile.TemporaryDirectory() as tmp:
        r = CliRunner().invoke(app, ["reproduce", "--quick", "--out", tmp, "--jobs", "2"])
        if r.exit_code != 0:
            raise SystemExit(r.output)
        return json.loads((Path(tmp) / "results.json").read_text())


if __name__ == "__main__":
    res = (json.loads(Path(sys.argv[1]).read_text()) if len(sys.argv) > 1 else run_quick())
    data = {"source": "tcawrist reproduce --quick --jobs 2 (tests/golden/make_reproduce_quick.py)",
            "tolerances": TOLERANCES, "numbers": numbers(res)}
    lines = [f"  {json.dumps(k)}: {json.dumps(v, allow_nan=True)}"
             for k, v in data["numbers"].items()]
    head = json.dumps({k: v for k, v in data.items() if k != "numbers"}, indent=1)[:-2]
    GOLDEN.write_text(head + ',\n "numbers": {\n' + ",\n".join(lines) + "\n }\n}\n")
    print(f"wrote {GOLDEN}: {len(data['numbers'])} numbers")
