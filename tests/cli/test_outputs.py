"""Outputs never destroy data; one error boundary; resource bounds; cache fallback; progress."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from tcawrist.cli.boundary import ErrorBoundary
from tcawrist.cli.limits import MAX_PERIODS, RunLengthError, check_run_length, nyquist_check
from tcawrist.cli.main import app
from tcawrist.cli.outputs import OutputError, Staged, check_folder, check_outputs

runner = CliRunner()


# ----------------------------------------------------------------------------- outputs
def test_check_outputs_refuses_what_would_lose_data(tmp_path: Path) -> None:
    old = tmp_path / "old.csv"
    old.write_text("keep")
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases = [
        ([(old, "--out")], {}, "old.csv exists; pass --overwrite to replace it"),
        ([(old, "--out")], {"overwrite": True, "inputs": [old]}, "is an input of this command"),
        ([(old, "--out")], {"overwrite": True, "never_overwrite": True}, "never overwritten"),
        ([(tmp_path, "--out")], {}, "is a folder; give a file name"),
        ([(afile / "x.csv", "--out")], {}, "afile is a file, not a folder"),
        ([(Path("/proc/nope/x.csv"), "--out")], {}, "cannot write in /proc"),
        ([(tmp_path / ("a" * 300), "--out")], {}, "longer than 255 bytes"),
        ([(tmp_path / "a\0b", "--out")], {}, "NUL character"),
        ([(tmp_path / "x", "--a"), (tmp_path / "x", "--b")], {}, "also the output of --a"),
    ]
    for targets, kw, msg in cases:
        with pytest.raises(OutputError, match=None) as exc:
            check_outputs(targets, **kw)
        assert msg in str(exc.value), (msg, str(exc.value))
    check_outputs([(old, "--out")], overwrite=True)  # allowed
    with pytest.raises(OutputError, match="is a file; --out names a folder"):
        check_folder(afile)
    assert old.read_text() == "keep"


def test_staged_writes_all_or_nothing(tmp_path: Path) -> None:
    out = tmp_path / "new" / "deep"
    a, b = out / "a.csv", out / "b.json"
    with pytest.raises(RuntimeError), Staged([a, b]) as st:
        st.path(a).write_text("half")
        raise RuntimeError("the plot failed")
    assert list(tmp_path.iterdir()) == []  # no folder, no staging folder, no half file
    with Staged([a, b]) as st:
        st.path(a).write_text("A")
        st.path(b).write_text("B")
        assert not a.exists()  # nothing in place before the end
    assert a.read_text() == "A" and b.read_text() == "B"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new"]
    # a file that appeared meanwhile is not replaced
    c = out / "c.txt"
    with pytest.raises(OutputError, match="appeared while the command ran"), \
            Staged([c]) as st:
        st.path(c).write_text("new")
        c.write_text("someone else's")
    assert c.read_text() == "someone else's"


def test_limits() -> None:
    assert check_run_length(120, 0.1) == 1200
    for dur, dt, msg in [(1e9, 0.1, "the limit is 1,000,000 periods"),
                         (0.002, 0.1, "shorter than one period"),
                         (10, math.inf, "finite number of seconds"),
                         (10, 1e-300, "in [0.0001, 10]"), (10, 1e9, "in [0.0001, 10]"),
                         (math.nan, 0.1, "finite time > 0")]:
        with pytest.raises(RunLengthError, match=None) as exc:
            check_run_length(dur, dt, kind="nmpc")
        assert msg in str(exc.value), str(exc.value)
    assert check_run_length(MAX_PERIODS * 0.1, 0.1) == MAX_PERIODS
    with pytest.raises(RunLengthError, match="Nyquist limit 5 Hz") as exc:
        nyquist_check(1e6, 0.1)
    assert "a constant" in str(exc.value)
    with pytest.raises(RunLengthError, match="sine of 1 Hz"):
        nyquist_check(9.0, 0.1)  # 9 Hz sampled at 10 Hz looks like 1 Hz
    assert "coarse staircase" in nyquist_check(2.0, 0.1)
    assert nyquist_check(1 / 60, 0.1) is None


# ----------------------------------------------------------------------------- CLI
def test_simulate_refuses_bounds_and_aliasing_at_once(tmp_path: Path) -> None:
    out = tmp_path / "o"
    for extra, msg in [
        (["--dt", "inf"], "--dt: the period must be a finite number of seconds"),
        (["--dt", "1e-300"], "in [0.0001, 10], got 1e-300"),
        (["--dt", "1e9"], "in [0.0001, 10], got 1e+09"),
        (["--duration", "2ms"], "--duration: 0.002 s is shorter than one period (--dt 0.1 s)"),
        (["--duration", "1e9s"], "the limit is 1,000,000 periods"),
        (["--freq", "1e6"], "--freq: 1e+06 Hz is at or above the Nyquist limit 5 Hz"),
        (["--links", "paper"], "--links paper: the printed link relations make the mass"),
        (["--dt", "abc"], "Invalid value for '--dt'"),
        (["--out", str(tmp_path / "f")], "is a file; --out names a folder"),
    ]:
        (tmp_path / "f").write_text("x")
        r = runner.invoke(app, ["simulate", "--out", str(out), *extra])
        assert r.exit_code == 2, (extra, r.output)
        lines = [s for s in r.output.splitlines() if s.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: "), (extra, r.output)
        assert msg in " ".join(r.output.split()), (extra, r.output)
    assert not out.exists()


def test_simulate_never_replaces_a_result_without_overwrite(tmp_path: Path) -> None:
    args = ["simulate", "--duration", "1s", "--method", "rk4", "--out", str(tmp_path)]
    assert runner.invoke(app, args).exit_code == 0
    before = (tmp_path / "simulate.csv").read_bytes()
    r = runner.invoke(app, [*args, "--amplitude", "1W"])
    assert r.exit_code == 2 and "simulate.csv exists; pass --overwrite" in r.output
    assert (tmp_path / "simulate.csv").read_bytes() == before
    r = runner.invoke(app, [*args, "--amplitude", "1W", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "simulate.csv").read_bytes() != before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tcawrist")]


def test_params_show_out_copies_a_preset_under_the_files_name(tmp_path: Path) -> None:
    from tcawrist import params

    f = tmp_path / "my_rig.toml"
    r = runner.invoke(app, ["params", "show", "twin", "--out", str(f)])
    assert r.exit_code == 0, r.output
    p = params.load(f)
    assert p.name == "my_rig" and "copy of 'twin'" in p.description
    assert p.twin == params.load("twin").twin
    r = runner.invoke(app, ["params", "show", str(f), "--out", str(f), "--overwrite"])
    assert r.exit_code == 2 and "is an input of this command" in r.output


def test_audit_json_is_checked_before_the_audit(tmp_path: Path) -> None:
    j = tmp_path / "a.json"
    j.write_text("{}")
    r = runner.invoke(app, ["audit", "paper", "--json", str(j)])
    assert r.exit_code == 2 and "a.json exists; pass --overwrite" in r.output
    assert j.read_text() == "{}"
    r = runner.invoke(app, ["audit", "paper", "--json", str(tmp_path / "x.txt")])
    assert r.exit_code == 2 and "must end in .json" in r.output


def _boundary_app() -> typer.Typer:
    a = typer.Typer(cls=ErrorBoundary, pretty_exceptions_enable=False)

    @a.command()
    def bug() -> None:
        raise KeyError("a bug")

    @a.command()
    def disk() -> None:
        raise OSError(28, "No space left on device", "/data/x.csv")

    @a.command()
    def value() -> None:
        raise ValueError("first line\nsecond line")

    return a


def test_the_boundary_gives_one_line_and_a_traceback_only_with_debug() -> None:
    a = _boundary_app()
    r = runner.invoke(a, ["disk"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert r.output.strip() == ("error: /data/x.csv: No space left on device; the disk is "
                                "full: free space or choose another path")
    r = runner.invoke(a, ["value"])
    assert r.exit_code == 2 and r.output.strip() == "error: first line; second line"
    r = runner.invoke(a, ["bug"])
    assert r.exit_code == 1 and r.output.startswith("error: internal error: KeyError")
    assert "--debug" in r.output and "Traceback" not in r.output
    r = runner.invoke(a, ["--debug", "bug"])
    assert isinstance(r.exception, KeyError)  # let through: the traceback is shown
    r = runner.invoke(a, ["bug"], env={"TCAWRIST_DEBUG": "1"})
    assert isinstance(r.exception, KeyError)


def test_rig_emulate_unknown_params_is_one_line() -> None:
    r = runner.invoke(app, ["rig", "emulate", "--params", "nope"])
    assert r.exit_code == 2
    assert r.output.startswith("error: --params: nope: no such parameter file or preset")


# ----------------------------------------------------------------------------- cache
def _fn() -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("hostile_cache_probe", [x], [ca.sin(x) * 3])


def test_a_corrupt_cache_is_rebuilt_and_an_unusable_one_falls_back(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from tcawrist.model import compiled

    if compiled.compiler_available() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("TCAWRIST_CACHE", str(tmp_path / "cache"))
    ref = float(_fn()(np.array([0.5, 1.0]))[0])
    # build the library without loading it (a loaded library must not change under the
    # process), then corrupt it as a crash during an earlier write would
    lib = compiled._build(compiled.compiler_available(), "probe", [_fn()], ("-O2",))
    assert lib is not None and lib.is_file()
    bad = lib.with_name("bad.so")
    bad.write_bytes(b"\x7fELF but truncated")
    bad.replace(lib)
    with caplog.at_level(logging.WARNING, logger="tcawrist.model.compiled"):
        fns = compiled.compile_functions("probe", [_fn()])
    assert "does not load" in caplog.text
    assert float(fns["hostile_cache_probe"](np.array([0.5, 1.0]))[0]) == pytest.approx(ref)
    assert lib.stat().st_size > 1000  # rebuilt
    # a cache that is a file, and one that cannot be created: the interpreter, same result
    for bad in (tmp_path / "afile", Path("/proc/nope/cache")):
        if bad.name == "afile":
            bad.write_text("x")
        monkeypatch.setenv("TCAWRIST_CACHE", str(bad))
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="tcawrist.model.compiled"):
            fns = compiled.compile_functions("probe", [_fn()])
        assert "using CasADi's interpreter" in caplog.text and "TCAWRIST_CACHE" in caplog.text
        out = fns["hostile_cache_probe"](np.array([0.5, 1.0]))
        assert float(out[0]) == pytest.approx(ref)


# ----------------------------------------------------------------------------- progress
def test_gif_rendering_reports_progress(tmp_path: Path) -> None:
    from tcawrist.params import load
    from tcawrist.sim.result import read_log
    from tcawrist.viz.animate import animate_log

    log = tmp_path / "l.csv"
    r = runner.invoke(app, ["simulate", "--duration", "1s", "--method", "rk4", "--out",
                            str(tmp_path)])
    assert r.exit_code == 0, r.output
    log = tmp_path / "simulate.csv"
    calls: list[tuple[float, float]] = []
    animate_log(load("paper"), read_log(log), tmp_path / "a.gif", max_frames=4, dpi=30,
                on_progress=lambda d, n: calls.append((d, n)))
    assert calls == [(1.0, 4.0), (2.0, 4.0), (3.0, 4.0), (4.0, 4.0)]
    assert json.dumps(calls)


def test_reproduce_never_replaces_an_earlier_report(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from tcawrist.cli.main import app

    (tmp_path / "results.json").write_text("{}")
    r = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "pass --overwrite" in r.output
    assert (tmp_path / "results.json").read_text() == "{}"
    assert not (tmp_path / "report.md").exists()
