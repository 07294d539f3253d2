"""Every example notebook executes: each ``examples/*.py`` (jupytext percent format) is
converted to a notebook and run by nbclient in a fresh kernel, on short settings
(``TCAWRIST_EXAMPLES_QUICK=1``). Without jupytext/nbclient the source runs as one
Python program instead (the same cells in order).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
NOTEBOOKS = sorted(p for p in EXAMPLES.glob("*.py"))
HAVE_NBCLIENT = all(importlib.util.find_spec(m) is not None
                    for m in ("jupytext", "nbclient", "ipykernel"))
#: Examples that need Gymnasium.
NEEDS_GYM = {"rl_wrist.py"}
#: Examples longer than the default suite's budget, run with -m slow.
SLOW = {"robustness_study.py", "compare_controllers.py", "fit_your_rig.py"}


def _params() -> list:
    out = []
    for p in NOTEBOOKS:
        marks = [pytest.mark.slow] if p.name in SLOW else []
        if p.name in NEEDS_GYM and importlib.util.find_spec("gymnasium") is None:
            marks.append(pytest.mark.skip(reason="needs Gymnasium: pip install 'tcawrist[gym]'"))
        out.append(pytest.param(p, marks=marks, id=p.stem))
    return out


def test_the_examples_are_found():
    names = {p.name for p in NOTEBOOKS}
    assert {"quickstart.py", "fit_your_rig.py", "compare_controllers.py",
            "robustness_study.py", "rl_wrist.py"} <= names
    for p in NOTEBOOKS:
        head = p.read_text().splitlines()[:12]
        assert any("format_name: percent" in line for line in head), p.name


@pytest.mark.parametrize("path", _params())
def test_example_executes(path: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("TCAWRIST_EXAMPLES_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    t0 = time.perf_counter()
    if HAVE_NBCLIENT:
        import jupytext
        import nbclient

        nb = jupytext.read(path)
        client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                         resources={"metadata": {"path": str(tmp_path)}})
        client.execute()
        errors = [o for c in nb.cells if c.cell_type == "code"
                  for o in c.get("outputs", []) if o.get("output_type") == "error"]
        assert not errors
        n_code = sum(c.cell_type == "code" for c in nb.cells)
        assert n_code >= 3
    else:
        code = f"exec(compile(open({str(path)!r}).read(), {path.name!r}, 'exec'))"
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=600, env={**os.environ})
        assert proc.returncode == 0, proc.stderr[-3000:]
    print(f"{path.name}: {time.perf_counter() - t0:.1f} s")
