"""Hostile input for every command: generated bad options, paths and files.

Each case runs one command line in a sandbox folder (the working directory, so that
default outputs land there too) holding existing results, inputs, folders, binary files,
a file where a folder is expected, and names that cannot be written. For every case:

* the exit code is 0 or 2 (the rig commands may also end with 1 for a port that cannot
  be opened: a rig fault, docs/hardware.md);
* the output holds no traceback and the command raised nothing but ``SystemExit``;
* on an error, the sandbox is exactly as before: no file or folder written, nothing
  changed, no staging folder left;
* on success, every file that existed before is untouched (``--overwrite`` is never
  generated).

Every case carries at least one mistake that the command must catch before any long
computation, so that a case costs milliseconds; the mistakes and the other options are
drawn from pools of plausible and hostile values. Hypothesis is derandomized (the same
cases every run). The default suite runs a few hundred cases per command; the ``slow``
variant 1 000 or more per command (``pytest -m slow tests/cli/test_hostile.py``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from unittest import mock

import pytest
import typer.main
import typer.testing
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tcawrist.cli.main import app

# ----------------------------------------------------------------------------- values
NUMBERS = ["0", "-1", "1", "0.1", "2", "7", "nan", "inf", "-inf", "1e309", "1e-300", "1e9",
           "-1e9", "abc", "", "0x10", "1,5", "3 W", "½", "1e", "--", "99999999999999999999"]
QUANTITIES = ["2ms", "1s", "0.5s", "1e9s", "inf", "-1s", "3 parsecs", "1min", "0", "abc", "",
              "1e-300s", "3W", "9W", "-3W", "0.2Hz", "1e6Hz", "5Hz", "nan", "1/60"]
WORDS = ["", "nope", "circle", "pid", "nmpc", "lqr", "PAPER", "paper", "twin", "calibrated",
         "twin-of-model", "sine", "step", "rk4", "adaptive", "derived", "paper ", "x" * 300,
         "../..", "-", "--help-me", "é", "a\tb"]
PATHS = ["existing.csv", "existing.toml", "out_exists", "out_exists/simulate.csv", "a_file",
         "a_file/x", "a_file/x.toml", "new/deep/x", "new/deep/x.toml", "new/x.json",
         "new/x.gif", "new/x.png", "new/r.parquet", "dir.toml", "dir.csv", "binary.bin",
         "binary.toml", "binary.csv", "empty.csv", "log.csv", "garbage.csv", "spec.toml",
         "bad_spec.toml", "calib.toml", "/proc/nope/x", "/proc/nope/x.toml", "a" * 300,
         "a" * 300 + ".toml", "", ".", "..", "ünï/çødé.csv", "x.txt", "x.gif", "-"]

#: Arm files and presets: good ones, a wrist file, a malformed TOML, an unknown key, an
#: empty file, four modules (a rig reads three IMUs), binaries, folders, nothing.
ARMS = ["arm3", "arm3_upright", "nope", "missing.toml", "arm_bad.toml", "arm_key.toml",
        "arm_empty.toml", "arm4.toml", "existing.toml", "binary.toml", "dir.toml", "a_file",
        "a_file/x.toml", ""]
BAD_ARMS = [a for a in ARMS if not a.startswith("arm3")]
FAN_CHANNELS = ["3,4,5", "3", "9", "9,10,3", "3,4", "0,1,2", "3,3,4", "6", "11", "12", "-1",
                "x", "", "nan", "3,4,5,9"]
FAN_DUTIES = ["0.5", "1,0.5,0", "0", "1", "-1", "nan", "inf", "1.5", "0.5,0.5", "x", ""]

vals = st.sampled_from
number = vals(NUMBERS)
quantity = vals(QUANTITIES)
word = vals(WORDS)
path = vals(PATHS)
anything = st.one_of(number, quantity, word, path)


def opt(name: str, values: st.SearchStrategy[str]) -> st.SearchStrategy[list[str]]:
    """``[name, value]``."""
    return values.map(lambda v: [name, v])


def flag(name: str) -> st.SearchStrategy[list[str]]:
    return st.just([name])


def fixed(*argv: str) -> st.SearchStrategy[list[str]]:
    return st.just(list(argv))


#: Mistakes every command has: an unknown option (an option without its value is drawn
#: separately, last on the line: anywhere else it would take the next word as its value).
UNKNOWN = st.one_of(fixed("--bogus"), opt("--no-such-option", anything), fixed("-Z"))
DANGLING = vals(["--out", "--params", "--duration", "--model", "--port", "--json", "--log"])


@dataclass
class Command:
    """How to drive one command: its words, its options and its early mistakes."""

    name: str
    prefix: list[str]
    options: list[st.SearchStrategy[list[str]]]
    mistakes: list[st.SearchStrategy[list[str]]]
    positional: st.SearchStrategy[list[str]] = field(default_factory=lambda: st.just([]))
    default_cases: int = 300
    extra_codes: frozenset[int] = frozenset()


COMMANDS: list[Command] = [
    Command(
        "simulate", ["simulate"],
        options=[opt("--input", word), opt("--tca", vals(["1", "2", "3", "4", "0", "-1", "x"])),
                 opt("--freq", quantity), opt("--amplitude", quantity),
                 opt("--duration", vals(["0.5s", "1s", "2ms", "1e9s", "-1s", "inf", "x"])),
                 opt("--params", st.one_of(word, path)), opt("--dt", number),
                 opt("--method", word), opt("--links", vals(["derived", "paper", "x"])),
                 opt("--out", path), opt("--format", vals(["csv", "parquet", "xls", ""]))],
        mistakes=[UNKNOWN, fixed("--dt", "inf"), fixed("--dt", "1e-300"), fixed("--dt", "1e9"),
                  fixed("--duration", "2ms"), fixed("--duration", "1e9s"),
                  fixed("--freq", "1e6"), fixed("--links", "paper"), fixed("--tca", "4"),
                  fixed("--amplitude", "99W"), fixed("--format", "xls"),
                  opt("--params", vals(["nope", "binary.toml", "dir.toml", "a_file/x.toml",
                                        "garbage.csv"])),
                  opt("--out", vals(["a_file", "a_file/x", "out_exists", "/proc/nope/x",
                                     "a" * 300]))]),
    Command(
        "track", ["track"],
        options=[opt("--trajectory", word), opt("--controller", word),
                 opt("--duration", number), opt("--lead-in", number), opt("--load", quantity),
                 opt("--wind", number), opt("--plant", st.one_of(word, path)),
                 opt("--model", st.one_of(word, path)), opt("--sizes", word),
                 opt("--out", path), opt("--seed", number), opt("--imu-noise", number),
                 opt("--method", word), opt("-o", vals(["radius_deg=80", "radius_deg=-1",
                                                       "period_s=0", "x", "radius=3", "a=b",
                                                       "period_s=inf"])),
                 opt("--skip", number), opt("--start", word), opt("--tcas-per-side", number)],
        mistakes=[UNKNOWN, fixed("--duration", "1e9"), fixed("--skip", "1000"),
                  fixed("--duration", "0.01", "--lead-in", "0"), fixed("--trajectory", "spiral"),
                  fixed("--controller", "lqr"), fixed("--load", "50 lb"), fixed("--wind", "0"),
                  fixed("--lead-in", "-1"), fixed("--sizes", "huge"), fixed("-o", "radius=3"),
                  opt("--model", vals(["nope", "binary.toml", "dir.toml"])),
                  opt("--plant", vals(["nope", "binary.bin", "dir.toml"])),
                  opt("--out", vals(["a_file", "a_file/x", "out_exists", "/proc/nope/x",
                                     "a" * 300]))]),
    Command(
        "audit", ["audit"],
        positional=st.one_of(word, path).map(lambda v: [v]),
        options=[opt("--circle-theta", number), opt("--json", path), flag("--fans"),
                 opt("--fan-gain", number)],
        mistakes=[UNKNOWN, opt("--circle-theta", vals(["0", "60", "-1", "nan", "abc"])),
                  opt("--fan-gain", vals(["-1", "21", "nan", "inf", "abc", ""])),
                  opt("--json", vals(["x.txt", "existing.csv", "a_file/x.json", "dir.csv",
                                      "/proc/nope/x.json", "out_exists"]))]),
    Command(
        "bandwidth", ["bandwidth"],
        options=[opt("--plant", st.one_of(word, path)), opt("--model", st.one_of(word, path)),
                 opt("--controller", word), flag("--fans"), opt("--fan-gain", number),
                 opt("--amplitude", number), opt("--tolerance", number),
                 opt("--f-min", number), opt("--f-max", number), opt("--precision", number),
                 opt("--json", path)],
        mistakes=[UNKNOWN, fixed("--controller", "lqr"), fixed("--amplitude", "60"),
                  fixed("--amplitude", "nan"), fixed("--tolerance", "0"),
                  fixed("--amplitude", "10", "--tolerance", "11"), fixed("--f-min", "0"),
                  fixed("--f-max", "2"), fixed("--f-min", "0.1", "--f-max", "0.05"),
                  fixed("--precision", "0.001"), fixed("--precision", "1"),
                  opt("--fan-gain", vals(["-1", "21", "nan", "inf", "abc"])),
                  fixed("--fans", "--model", "calibrated", "--plant", "calibrated"),
                  opt("--model", vals(["nope", "binary.toml", "dir.toml"])),
                  opt("--plant", vals(["nope", "binary.bin", "dir.toml"])),
                  opt("--json", vals(["x.txt", "existing.csv", "a_file/x.json", "dir.csv",
                                      "/proc/nope/x.json", "out_exists"]))],
        default_cases=150),
    Command(
        "params show", ["params", "show"],
        positional=st.one_of(word, path).map(lambda v: [v]),
        options=[flag("--toml"), opt("--out", path)],
        mistakes=[UNKNOWN, opt("--out", vals(["x.txt", "existing.toml", "a_file/x.toml",
                                              "dir.toml", "/proc/nope/x.toml",
                                              "a" * 300 + ".toml"]))],
        ),
    Command("params list", ["params", "list"], options=[], mistakes=[UNKNOWN],
            positional=st.one_of(st.just([]), anything.map(lambda v: [v])), default_cases=150),
    Command(
        "show", ["show"],
        options=[opt("--theta", number), opt("--phi", number),
                 opt("--params", st.one_of(word, path)), opt("--out", path),
                 opt("--log", path), opt("--gif", path), opt("--fps", number),
                 opt("--max-frames", number)],
        mistakes=[UNKNOWN, fixed("--theta", "200"), fixed("--fps", "0"),
                  fixed("--max-frames", "0"), fixed("--theta", "nan"),
                  opt("--out", vals(["x.txt", "a_file/x.png", "/proc/nope/x.png"])),
                  opt("--log", vals(["binary.csv", "dir.csv", "garbage.csv", "empty.csv",
                                     "nope.csv", "existing.toml"])),
                  fixed("--gif", "x.gif")]),
    Command(
        "identify", ["identify"],
        positional=path.map(lambda v: [v]),
        options=[opt("--params", st.one_of(word, path)), opt("--out", path),
                 opt("--fit", vals(["k", "c,C_th", "nonsense", "", "k,k", "lam9",
                                    "fan_gain", "fan_gain,fan_exponent", "fan_gain,k",
                                    "fan_exponent"])),
                 opt("--fix", vals(["k", "nonsense", ""])), opt("--holdout", number),
                 opt("--report", path), opt("--plot", path),
                 opt("--pose-noise-deg", number), opt("--temp-noise-C", number),
                 opt("--steps-per-sample", number)],
        mistakes=[UNKNOWN, fixed("--holdout", "2"), fixed("--holdout", "nan"),
                  fixed("--steps-per-sample", "0"), fixed("--out", "x.txt"),
                  fixed("--fit", "nonsense"), fixed("--params", "nope"),
                  fixed("--pose-noise-deg", "-1")],
        ),
    Command(
        "sweep run", ["sweep", "run"],
        positional=path.map(lambda v: [v]),
        options=[opt("--out", path), opt("--jobs", number), opt("--case", word),
                 flag("--retry-failed"), opt("--synthetic", number), flag("--dry-run"),
                 opt("--ray-address", vals(["x:1", "auto"]))],
        mistakes=[UNKNOWN, fixed("--jobs", "0"), fixed("--jobs", "-1"),
                  fixed("--out", "x.csv"), fixed("--synthetic", "-1"),
                  fixed("--synthetic", "nan"),
                  fixed("--ray-address", "host:1", "--jobs", "2")],
        ),
    Command(
        "sweep report", ["sweep", "report"],
        positional=path.map(lambda v: [v]),
        options=[opt("--out", path), opt("--metric", word), opt("--param", word),
                 opt("--worst", number), opt("--spec", path)],
        mistakes=[UNKNOWN, fixed("--worst", "-1"),
                  st.just(["binary.bin"]), st.just(["existing.csv"]), st.just(["dir.csv"])],
        ),
    Command(
        "reproduce", ["reproduce"],
        options=[flag("--quick"), opt("--out", path), opt("--jobs", number)],
        mistakes=[UNKNOWN, fixed("--jobs", "-1"), fixed("--jobs", "abc"),
                  opt("--out", vals(["a_file", "a_file/x", "/proc/nope/x", "a" * 300]))]),
    Command(
        "rig emulate", ["rig", "emulate", "--die-after", "0.05"],
        options=[opt("--speed", vals(["0", "-1", "inf", "nan", "1e9", "abc", "5", "100"])),
                 opt("--params", st.one_of(word, path)), opt("--drop", number),
                 opt("--corrupt", number), opt("--delay-ms", number),
                 opt("--boot-delay", number), opt("--protocol-version", number),
                 opt("--mount-yaw-deg", number), opt("--imu-noise-deg", number),
                 opt("--therm", vals(["c_min_J_per_K=0.5", "x=1", "c_min_J_per_K=-1", "a"])),
                 opt("--trace", path), opt("--fan-channels", vals(FAN_CHANNELS)),
                 opt("--fan-max-rpm", number), opt("--fan-stall-after", number),
                 opt("--fan-stall", vals(["1", "2", "3", "0", "4", "-1", "x"])),
                 opt("--arm", vals(ARMS)), opt("--arm-plant", vals(["twin", "nominal", "x"]))],
        mistakes=[UNKNOWN, fixed("--params", "nope"), fixed("--params", "binary.toml"),
                  fixed("--params", "dir.toml"), fixed("--speed", "0"),
                  fixed("--drop", "1.5"), fixed("--therm", "x=1"),
                  fixed("--trace", "out_exists"), fixed("--trace", "a_file/x"),
                  # the fan and arm options (each mistake names the options it relies on)
                  opt("--fan-channels", vals(["3,4", "0,1,2", "3,3,4", "6", "11", "12", "-1",
                                              "x", "", "3,4,5,9"])),
                  opt("--fan-max-rpm", vals(["-1", "0", "nan", "inf", "1e9", "abc"])),
                  vals(["-1", "nan", "inf", "1e9", "x"]).map(
                      lambda v: ["--fan-stall-after", v, "--fan-channels", "3,4,5"]),
                  fixed("--fan-stall", "4", "--fan-channels", "3,4,5", "--fan-stall-after", "1"),
                  fixed("--fan-stall", "0", "--fan-channels", "9", "--fan-stall-after", "1"),
                  opt("--arm", vals(BAD_ARMS)),
                  fixed("--arm", "arm3", "--arm-plant", "bogus"),
                  fixed("--arm", "arm3", "--fan-channels", "9"),
                  fixed("--arm", "arm3", "--imu-pty"),
                  fixed("--arm", "arm3", "--params", "calibrated")]),
    Command(
        "rig calibrate", ["rig", "calibrate"],
        options=[opt("--port", st.one_of(vals(["/dev/ttyNOPE", ""]), path)),
                 opt("--out", path), opt("--seconds", number), opt("--mount-yaw-deg", number),
                 opt("--probe-power", number), opt("--probe-time", number),
                 opt("--imu-baud", number), opt("--params", st.one_of(word, path)),
                 opt("--channels", vals(["0,1,2", "0,0,0", "1,2", "x", "0,1,12"])),
                 opt("--speed", number), opt("--boot-wait", number),
                 opt("--arm", vals(ARMS))],
        mistakes=[UNKNOWN, fixed("--seconds", "0"), fixed("--speed", "0"),
                  fixed("--out", "x.txt"), fixed("--out", "existing.toml"),
                  fixed("--imu-baud", "3"), fixed("--probe-power", "-1"),
                  fixed("--params", "nope"), fixed("--channels", "0,0,0"),
                  fixed("--out", "a_file/x.toml"), fixed("--boot-wait", "1e9"),
                  opt("--arm", vals(BAD_ARMS)),
                  fixed("--arm", "arm3", "--probe-power", "1"),
                  fixed("--arm", "arm3", "--imu-port", "/dev/ttyNOPE1"),
                  fixed("--arm", "arm3", "--channels", "0,1,2,3"),
                  fixed("--arm", "arm3", "--params", "calibrated"),
                  vals(["nan", "inf", "1e9"]).map(
                      lambda v: ["--arm", "arm3", "--mount-yaw-deg", v])],
        extra_codes=frozenset({1})),
    Command(
        "rig run", ["rig", "run", "--port", "/dev/ttyNOPE"],
        options=[opt("--controller", word), opt("--trajectory", word),
                 opt("--duration", number), opt("--rate", number),
                 opt("--calibration", path), opt("--out", path),
                 opt("--model", st.one_of(word, path)),
                 opt("--channels", vals(["0,1,2", "0,0,0", "1,2", "x"])),
                 opt("--duty-cap", number), opt("-o", vals(["radius_deg=80", "x", "a=b"])),
                 opt("--reconnect-s", number), opt("--stale-ms", number),
                 opt("--speed", number), opt("--boot-wait", number),
                 opt("--thermal-memory", path), opt("--imu-baud", number),
                 opt("--fan-channels", vals(FAN_CHANNELS)), opt("--fan-duty", vals(FAN_DUTIES)),
                 flag("--no-fan-tach"), opt("--arm", vals(ARMS)), opt("--lead-in", number)],
        mistakes=[UNKNOWN, fixed("--stale-ms", "1e9"), fixed("--rate", "0"),
                  fixed("--controller", "lqr"), fixed("--trajectory", "spiral"),
                  fixed("--duration", "1e9"), fixed("--duty-cap", "2"),
                  fixed("--channels", "1,2"), fixed("--speed", "inf"),
                  opt("--calibration", vals(["binary.bin", "dir.toml", "calib.toml",
                                             "nope.toml"])),
                  opt("--out", vals(["a_file", "a_file/x", "out_exists"])),
                  fixed("--reconnect-s", "-1"),
                  # the fan and arm options (each mistake names the options it relies on;
                  # a model with a [fan] section only comes with a mistake)
                  fixed("--fan-channels", "3,4,5", "--model", "paper"),
                  fixed("--no-fan-tach", "--model", "paper"),
                  vals(["3,4", "0,6,7", "9,10,11", "3,3,4", "-3,4,5", "3,4,x", "", "3,4,12"]).map(
                      lambda v: ["--model", "fans.toml", "--fan-channels", v]),
                  fixed("--model", "fans.toml", "--fan-channels", "3,4,5", "--channels", "0,1,5"),
                  vals(["-1", "nan", "inf", "1.5", "0.5,0.5", "x", ""]).map(
                      lambda v: ["--model", "fans.toml", "--fan-duty", v]),
                  vals(["pid-paper-fans", "pid-tuned-fans", "nmpc-fans"]).map(
                      lambda c: ["--model", "fans.toml", "--fan-duty", "0.5", "--controller", c]),
                  opt("--arm", vals(BAD_ARMS)),
                  vals(["-1", "nan", "inf", "1e9", "abc"]).map(
                      lambda v: ["--arm", "arm3", "--lead-in", v]),
                  fixed("--arm", "arm3", "--fan-duty", "0.5"),
                  fixed("--arm", "arm3", "--no-fan-tach"),
                  fixed("--arm", "arm3", "--model", "twin"),
                  fixed("--arm", "arm3", "--controller", "nmpc-fans"),
                  fixed("--arm", "arm3", "--channels", "0,1,2,3,4,5")],
        extra_codes=frozenset({1})),
]


# ----------------------------------------------------------------------------- sandbox
def _make_sandbox(root: Path) -> None:
    from tcawrist import params

    root.mkdir(parents=True, exist_ok=True)
    (root / "existing.csv").write_text("t_s,theta_deg\n0,0\n")
    (root / "existing.toml").write_text(params.to_toml(params.load("paper")))
    (root / "out_exists").mkdir()
    for name in ("simulate.csv", "simulate.png", "track_circle_nmpc.csv",
                 "track_circle_nmpc_metrics.json", "track_circle_nmpc_top_view.png",
                 "rig_circle_pid.csv"):
        (root / "out_exists" / name).write_text(f"an earlier result: {name}\n")
    (root / "a_file").write_text("a plain file\n")
    (root / "dir.toml").mkdir()
    (root / "dir.csv").mkdir()
    blob = bytes(range(256)) * 4
    for name in ("binary.bin", "binary.toml", "binary.csv"):
        (root / name).write_bytes(blob)
    (root / "empty.csv").write_text("")
    (root / "garbage.csv").write_text("theta_deg,phi_deg\nnan,inf\n1,2,3\n")
    (root / "bad_spec.toml").write_text("[study\nname = 1\n")
    spec = Path(__file__).resolve().parents[2] / "examples" / "sweeps" / "robustness.toml"
    (root / "spec.toml").write_text(spec.read_text())
    (root / "calib.toml").write_text("rest_quaternion = 'x'\n")
    # parameter sets with fans, and arm files good and bad, for the rig's fan and arm options
    import dataclasses

    base = params.load("paper")
    for name, placement in (("fans", "per_tca"), ("fans_shared", "shared")):
        fan = params.FanParams(placement=params.FanPlacement(placement))
        (root / f"{name}.toml").write_text(
            params.to_toml(dataclasses.replace(base, name=name, fan=fan)))
    module = "[[module]]\npreset = 'mini'\n"
    (root / "arm_bad.toml").write_text("[[module]\npreset = 'mini'\n")
    (root / "arm_key.toml").write_text(module + "bogus = 1\n")
    (root / "arm_empty.toml").write_text("")
    (root / "arm4.toml").write_text(module * 4)
    # a real log of `tcawrist simulate` (2 s), for show and identify
    from tcawrist.model import WristModel
    from tcawrist.sim import simulate
    from tcawrist.sim.inputs import OpenLoopInput

    p = params.load("paper")
    drive = OpenLoopInput(shape="step", tcas=(1,), amplitude_W=2.0, freq_Hz=0.0)
    simulate(WristModel(p), drive, 2.0, dt=0.1, method="rk4").save(root / "log.csv")


def _snapshot(root: Path) -> dict[str, str]:
    """Every path under ``root`` with the hash of its content (folders: 'dir')."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
        for f in filenames:
            full = os.path.join(dirpath, f)
            rel = os.path.relpath(full, root)
            if os.path.islink(full):
                out[rel] = "link:" + os.readlink(full)
                continue
            with open(full, "rb") as fh:
                out[rel] = hashlib.sha1(fh.read()).hexdigest()
    return out


def _restore(root: Path, before: dict[str, str]) -> None:
    """Remove what a successful case added (its outputs) so that the next case starts equal."""
    now = _snapshot(root)
    for rel in sorted(set(now) - set(before), key=len, reverse=True):
        full = root / rel
        if full.is_symlink() or full.is_file():
            full.unlink()
        elif full.is_dir():
            shutil.rmtree(full, ignore_errors=True)


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    root = tmp_path_factory.mktemp("hostile") / "box"
    _make_sandbox(root)
    cwd = os.getcwd()
    os.chdir(root)
    # the command tree is built once (typer rebuilds it on every CliRunner.invoke)
    command = typer.main.get_command(app)
    with mock.patch.object(typer.testing, "_get_command", lambda _app: command):
        try:
            yield root
        finally:
            os.chdir(cwd)


RUNNER = typer.testing.CliRunner()


def _check(root: Path, cmd: Command, argv: list[str]) -> int:
    before = _snapshot(root)
    res = RUNNER.invoke(app, argv)
    out = res.output
    allowed = {0, 2} | set(cmd.extra_codes)
    assert res.exit_code in allowed, (argv, res.exit_code, out[-2000:])
    if res.exit_code == 1:  # a rig fault: only a port that cannot be opened
        assert "port" in out, (argv, out[-2000:])
    assert "Traceback" not in out, (argv, out[-2000:])
    assert res.exception is None or isinstance(res.exception, SystemExit), (
        argv, repr(res.exception), out[-2000:])
    if res.exit_code != 0:
        assert "error:" in out, (argv, out[-2000:])
        after = _snapshot(root)
        assert after == before, (argv, {k: after.get(k) for k in set(after) ^ set(before)},
                                 out[-1000:])
    else:
        after = _snapshot(root)
        changed = [k for k, v in before.items() if after.get(k) != v]
        assert not changed, (argv, changed, out[-1000:])
        _restore(root, before)
    return res.exit_code


def _argv(cmd: Command) -> st.SearchStrategy[list[str]]:
    """A command line with 0-3 drawn options and 1-2 mistakes, in a drawn order."""
    any_opt = st.one_of(*cmd.options) if cmd.options else st.nothing()
    parts = st.tuples(st.lists(any_opt, max_size=3 if cmd.options else 0),
                      st.lists(st.one_of(*cmd.mistakes), min_size=1, max_size=2),
                      cmd.positional, st.one_of(st.just([]), DANGLING.map(lambda d: [d])))
    return parts.flatmap(lambda p: st.permutations([*_unshadowed(p[0], p[1]), *p[1]]).map(
        lambda items, pos=p[2], tail=p[3]: cmd.prefix + pos
        + [a for item in items for a in item] + tail))


def _unshadowed(options: list[list[str]], mistakes: list[list[str]]) -> list[list[str]]:
    """The options that do not repeat an option of a mistake (the last occurrence would win
    and turn the mistake into a valid, long run)."""
    names = {a for m in mistakes for a in m if a.startswith("-")}
    return [o for o in options if o[0] not in names]


#: Cases run and exit codes seen, per command (``pytest -s`` prints them).
CASES: dict[str, dict[int, int]] = {}


def _run_property(sandbox: Path, cmd: Command, n: int) -> None:
    seen: dict[int, int] = {}
    lines: set[tuple[str, ...]] = set()

    @settings(max_examples=n, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])
    @given(_argv(cmd))
    def prop(argv: list[str]) -> None:
        code = _check(sandbox, cmd, argv)
        seen[code] = seen.get(code, 0) + 1
        lines.add(tuple(argv))

    prop()
    CASES[cmd.name] = seen
    print(f"{cmd.name}: {sum(seen.values())} cases, {len(lines)} distinct command lines, "
          f"exit codes {dict(sorted(seen.items()))}")
    # the generator really varies: most drawn command lines differ
    assert len(lines) >= 0.8 * n, (len(lines), n)


_IDS: Callable[[Command], str] = lambda c: c.name.replace(" ", "-")  # noqa: E731


@pytest.mark.parametrize("cmd", COMMANDS, ids=_IDS)
def test_hostile_input(sandbox: Path, cmd: Command) -> None:
    _run_property(sandbox, cmd, cmd.default_cases)


@pytest.mark.slow
@pytest.mark.parametrize("cmd", COMMANDS, ids=_IDS)
def test_hostile_input_many(sandbox: Path, cmd: Command) -> None:
    _run_property(sandbox, cmd, max(1000, 5 * cmd.default_cases))


def test_the_sandbox_offers_every_kind_of_hostile_path(sandbox: Path) -> None:
    """The pools reach what the harness claims: results, folders, binaries, a file as a
    folder, unwritable and too long names, a real log."""
    assert (sandbox / "out_exists" / "simulate.csv").is_file()
    assert (sandbox / "dir.toml").is_dir() and (sandbox / "a_file").is_file()
    assert b"\0" in (sandbox / "binary.toml").read_bytes()
    assert (sandbox / "log.csv").read_text().startswith("t_s,")
    assert not Path("/proc/nope").exists()
    assert len(("a" * 300).encode()) > 255
    assert {"a_file/x", "/proc/nope/x", "binary.toml", "dir.toml"} <= set(PATHS)


# ------------------------------------------------------------- the rig's fan and arm options
RUN = ["rig", "run", "--port", "/dev/ttyNOPE"]
EMULATE = ["rig", "emulate", "--die-after", "0.05"]
CALIBRATE = ["rig", "calibrate", "--port", "/dev/ttyNOPE", "--out", "new_calib.toml"]
FANS, SHARED = ["--model", "fans.toml"], ["--model", "fans_shared.toml"]
BAD_ARM_FILES = [("nope", "nope: no such arm file or preset (presets: arm3"),
                 ("missing.toml", "missing.toml: no such arm file or preset"),
                 ("arm_bad.toml", "arm_bad.toml: not valid TOML"),
                 ("arm_key.toml", "module[1].bogus: unknown key"),
                 ("arm_empty.toml", "module: need at least one [[module]] table"),
                 ("arm4.toml", "has 4 modules; a rig reads at most 3 IMUs"),
                 ("existing.toml", "existing.toml: environment: unknown key"),
                 ("binary.toml", "binary.toml: cannot read"),
                 ("dir.toml", "dir.toml: cannot read"),
                 ("", "--arm: empty; give an arm preset (arm3, arm3_upright) or a TOML file")]
#: (command line, what its one-line error must say). Each is refused before a port is opened.
NEW_RIG_OPTION_ERRORS: list[tuple[list[str], str]] = [
    # rig run: fans
    ([*RUN, "--fan-channels", "3,4,5"], "--model paper has no [fan] section"),
    ([*RUN, "--fan-duty", "0.5"], "--model paper has no [fan] section"),
    ([*RUN, "--no-fan-tach"], "--no-fan-tach: --model paper has no [fan] section"),
    ([*RUN, *FANS, "--fan-channels", "3,4"],
     "--fan-channels: the [fan] section has 3 fan(s) (per_tca), got 2 channel(s)"),
    ([*RUN, *SHARED, "--fan-channels", "3,4,5"],
     "--fan-channels: the [fan] section has 1 fan(s) (shared), got 3 channel(s)"),
    ([*RUN, *FANS, "--fan-channels", "3,4,5,9"], "the [fan] section has 3 fan(s)"),
    ([*RUN, *FANS, "--fan-channels", "-3,4,5"], "--fan-channels: channels are 0..11"),
    ([*RUN, *FANS, "--fan-channels", "3,4,12"], "--fan-channels: channels are 0..11"),
    ([*RUN, *FANS, "--fan-channels", "3,4,x"], "--fan-channels: expected integers like 3,4,5"),
    ([*RUN, *FANS, "--fan-channels", ""], "--fan-channels: expected integers like 3,4,5"),
    ([*RUN, *FANS, "--fan-channels", "nan"], "--fan-channels: expected integers like 3,4,5"),
    ([*RUN, *FANS, "--fan-channels", "0,6,7"], "fan channels: 0 cannot drive a fan; the "
     "firmware allows channels 3, 4, 5, 9, 10"),
    ([*RUN, *FANS, "--fan-channels", "9,10,11"], "fan channels: 11 cannot drive a fan"),
    ([*RUN, *FANS, "--fan-channels", "3,3,4"], "fan channels: must be distinct"),
    # a TCA channel and a fan channel on one timer
    ([*RUN, *FANS, "--fan-channels", "3,4,5", "--channels", "0,1,5"],
     "fan channel 3 shares its timer with TCA channel 5"),
    ([*RUN, *FANS, "--channels", "0,1,4"], "fan channel 3 shares its timer with TCA channel 4"),
    ([*RUN, *SHARED, "--fan-channels", "9", "--channels", "6,7,11"],
     "fan channel 9 shares its timer with TCA channel 11"),
    *[([*RUN, *FANS, "--fan-duty", v], "--fan-duty: need 1 or 3 duties in [0, 1]")
      for v in ("-1", "nan", "inf", "-inf", "1.5", "1e309", "0.5,0.5", "1,1,1,1", "0.5,nan,1")],
    ([*RUN, *FANS, "--fan-duty", "x"], "--fan-duty: expected a duty in [0, 1] or one per fan"),
    ([*RUN, *FANS, "--fan-duty", ""], "--fan-duty: expected a duty in [0, 1] or one per fan"),
    ([*RUN, *FANS, "--fan-duty", "0.5", "--controller", "nmpc-fans"],
     "--fan-duty: holds the fans at a fixed duty, but 'nmpc-fans' drives them"),
    ([*RUN, "--fan-duty", "1", "--controller", "pid-paper-fans"],
     "but 'pid-paper-fans' drives them"),
    # rig run: the arm
    *[([*RUN, "--arm", a], msg) for a, msg in BAD_ARM_FILES],
    *[([*RUN, "--arm", "arm3", "--lead-in", v], "--lead-in: must be in [0, 3600] s")
      for v in ("-1", "nan", "inf", "1e9")],
    ([*RUN, "--arm", "arm3", "--lead-in", "abc"], "Invalid value for '--lead-in'"),
    ([*RUN, "--lead-in", "5"], "--lead-in: only with --arm"),
    ([*RUN, "--arm", "arm3", "--fan-channels", "9"], "fans are for one wrist"),
    ([*RUN, "--arm", "arm3", "--fan-duty", "0.5"], "fans are for one wrist"),
    ([*RUN, "--arm", "arm3", "--no-fan-tach"], "fans are for one wrist"),
    ([*RUN, "--arm", "arm3", "--model", "twin"], "--model: with --arm the arm file (arm3)"),
    ([*RUN, "--arm", "arm3", "--controller", "pid-paper-fans"],
     "--controller: expected one of pid-paper, pid-tuned, nmpc, nmpc-open-loop"),
    ([*RUN, "--arm", "arm3", "--channels", "0,1,2,3,4,5"],
     "--channels: need 9 distinct channels in 0..11"),
    ([*RUN, "--arm", "arm3", "--channels", "0,1,2,3,4,5,6,7,7"], "need 9 distinct channels"),
    ([*RUN, "--arm", "arm3", "--calibration", "calib.toml"],
     "a calibration of one IMU; the arm has 3"),
    ([*RUN, "--arm", "arm3", "--imu-port", "/dev/ttyNOPE1"], "--imu-port: an arm's IMUs"),
    # rig emulate: fans
    ([*EMULATE, "--fan-channels", "3,4"], "--fan-channels: one (shared) or three"),
    ([*EMULATE, "--fan-channels", "0,1,2"], "fan channels: 0 cannot drive a fan"),
    ([*EMULATE, "--fan-channels", "6"], "fan channels: 6 cannot drive a fan"),
    ([*EMULATE, "--fan-channels", "11"], "fan channels: 11 cannot drive a fan"),
    ([*EMULATE, "--fan-channels", "3,3,4"], "fan channels: must be distinct"),
    ([*EMULATE, "--fan-channels", "12"], "--fan-channels: channels are 0..11"),
    ([*EMULATE, "--fan-channels", "-1"], "--fan-channels: channels are 0..11"),
    ([*EMULATE, "--fan-channels", "x"], "--fan-channels: expected integers"),
    ([*EMULATE, "--fan-channels", "3", "--params", "fans.toml"],
     "1 fan(s), but the [fan] section of fans.toml has 3"),
    *[([*EMULATE, "--fan-max-rpm", v], "--fan-max-rpm: must be in [100, 60000] rpm")
      for v in ("-1", "0", "nan", "inf", "1e9")],
    ([*EMULATE, "--fan-max-rpm", "abc"], "Invalid value for '--fan-max-rpm'"),
    *[([*EMULATE, "--fan-stall-after", v, "--fan-channels", "3,4,5"],
       "--fan-stall-after: must be in [0, 1e+06] (emulated s)") for v in ("-1", "nan", "inf")],
    ([*EMULATE, "--fan-stall-after", "1"], "--fan-stall-after: needs --fan-channels"),
    ([*EMULATE, "--fan-stall", "2"], "--fan-stall: needs --fan-channels"),
    ([*EMULATE, "--fan-stall", "0", "--fan-channels", "3,4,5", "--fan-stall-after", "1"],
     "--fan-stall: a fan of --fan-channels, 1..3, got 0"),
    ([*EMULATE, "--fan-stall", "2", "--fan-channels", "9", "--fan-stall-after", "1"],
     "--fan-stall: a fan of --fan-channels, 1..1, got 2"),
    ([*EMULATE, "--fan-stall", "1", "--fan-channels", "3,4,5"],
     "--fan-stall: says which fan stalls at --fan-stall-after"),
    ([*EMULATE, "--fan-stall", "x", "--fan-channels", "3"], "Invalid value for '--fan-stall'"),
    # rig emulate: the arm
    *[([*EMULATE, "--arm", a], msg) for a, msg in BAD_ARM_FILES],
    ([*EMULATE, "--arm", "arm3", "--arm-plant", "bogus"],
     "--arm-plant: expected twin or nominal, got 'bogus'"),
    ([*EMULATE, "--arm-plant", "nominal"], "--arm-plant: only with --arm"),
    ([*EMULATE, "--arm", "arm3", "--fan-channels", "9"], "no --fan-channels and no --imu-pty"),
    ([*EMULATE, "--arm", "arm3", "--imu-pty"], "no --fan-channels and no --imu-pty"),
    ([*EMULATE, "--arm", "arm3", "--params", "calibrated"], "--params: with --arm the arm file"),
    # rig calibrate --arm
    *[([*CALIBRATE, "--arm", a], msg) for a, msg in BAD_ARM_FILES],
    ([*CALIBRATE, "--arm", "arm3", "--probe-power", "1"],
     "--probe-power: identifies one wrist's IMU yaw"),
    ([*CALIBRATE, "--arm", "arm3", "--imu-port", "/dev/ttyNOPE1"], "--imu-port: an arm's IMUs"),
    ([*CALIBRATE, "--arm", "arm3", "--channels", "0,1,2,3"],
     "--channels: need 9 distinct channels in 0..11"),
    ([*CALIBRATE, "--arm", "arm3", "--params", "calibrated"], "--params: with --arm the arm file"),
    *[([*CALIBRATE, "--arm", "arm3", "--mount-yaw-deg", v],
       "--mount-yaw-deg: must be in [-360, 360] deg") for v in ("nan", "inf", "1e9")],
    ([*CALIBRATE, "--arm", "arm3", "--out", "existing.toml"], "--out: existing.toml exists"),
    ([*CALIBRATE, "--arm", "arm3", "--out", "a_file/x.toml"], "--out:"),
]


def _rig_case_id(argv: list[str]) -> str:
    prefix = {"run": RUN, "emulate": EMULATE, "calibrate": CALIBRATE}[argv[1]]
    return " ".join([argv[1], *argv[len(prefix):]])


@pytest.mark.parametrize(("argv", "message"), NEW_RIG_OPTION_ERRORS,
                         ids=[_rig_case_id(a) for a, _ in NEW_RIG_OPTION_ERRORS])
def test_rig_fan_and_arm_options_are_one_line_errors(sandbox: Path, argv: list[str],
                                                     message: str) -> None:
    """A bad fan or arm option ends the command before any port is opened: exit 2, one line
    naming the problem, no traceback, nothing written."""
    before = _snapshot(sandbox)
    res = RUNNER.invoke(app, argv)
    out = res.output
    assert res.exit_code == 2, (argv, res.exit_code, out[-2000:])
    assert res.exception is None or isinstance(res.exception, SystemExit), (argv, out)
    assert out.count("\n") == 1 and out.startswith("error: "), (argv, out)
    assert message in out, (argv, out)
    assert "Traceback" not in out and "port /dev/ttyNOPE" not in out, (argv, out)
    assert _snapshot(sandbox) == before, argv
