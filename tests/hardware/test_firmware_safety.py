"""Device-side safety of the firmware in simavr: pin levels from reset, the hardware
watchdog on a stopped tick, the worst-case thermal cut; and the channel map in the
firmware, the simavr harness and the docs agreeing with each other.

The simavr harness (``firmware/sim/tcasim.c``) prints each change of a channel pin's
level as the datasheet defines it (input = low through the gate pull-down; connected
compare output = pulsing iff OCR > 0; else the PORT bit), "reset" lines and the frames
the firmware sends.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tcawrist.hardware import protocol as p

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
PRESETS = ROOT / "src" / "tcawrist" / "presets"
HAVE_SIM = shutil.which("avr-gcc") is not None and Path("/usr/include/simavr/sim_avr.h").exists()
needs_sim = pytest.mark.skipif(not HAVE_SIM, reason="needs avr-gcc and libsimavr-dev")

TCCR0B = 0x45  # Timer0 clock select: writing 0 stops the 1 ms tick
FULL = 65535


def config() -> dict[str, int]:
    """Integer ``#define``s of firmware/src/config.h (the defaults the ELF is built with)."""
    text = (FIRMWARE / "src" / "config.h").read_text()
    out = {}
    for name, value in re.findall(r"^#define\s+(\w+)\s+(\d+)u?L?\b", text, re.M):
        out[name] = int(value)
    out.setdefault("THERM_BOOT_C", out["THERM_T_AMB_MAX_C"])
    return out


@dataclass
class SimRun:
    msgs: list[tuple[int, p.Message]] = field(default_factory=list)  # (sim ms, message)
    pins: list[tuple[int, int, int]] = field(default_factory=list)  # (sim us, channel, level)
    resets: list[int] = field(default_factory=list)  # sim us
    probes: dict[int, list[int]] = field(default_factory=dict)
    timers: dict[int, list[int]] = field(default_factory=dict)  # ICRn, TCCRnB per group

    def telemetry(self) -> list[tuple[int, p.Telemetry]]:
        return [(t, m) for t, m in self.msgs if isinstance(m, p.Telemetry)]

    def level(self, ch: int, t_us: int) -> int:
        """Level of channel ``ch``'s pin at sim time ``t_us``."""
        lv = 0
        for t, c, v in self.pins:
            if t > t_us:
                break
            if c == ch:
                lv = v
        return lv

    def edges(self, ch: int, level: int) -> list[int]:
        return [t for t, c, v in self.pins if c == ch and v == level and t > 0]


def send(ms: int, msg: p.Message) -> str:
    return f"send {ms} {p.encode(msg).hex()}"


def run_sim(script: list[str], name: str) -> SimRun:
    res = subprocess.run(
        ["make", "-C", str(FIRMWARE), "sim"], capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stdout + res.stderr
    path = FIRMWARE / "build" / f"sim_{name}.txt"
    path.write_text("\n".join(sorted(script, key=lambda s: int(s.split()[1]))) + "\n")
    out = subprocess.run(
        [str(FIRMWARE / "build" / "tcasim"), str(FIRMWARE / "build" / "tcawrist.elf"), str(path)],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    ).stdout
    run = SimRun()
    dec = p.Decoder()
    for line in out.splitlines():
        parts = line.split()
        if parts[:1] == ["rx"]:
            run.msgs += [(int(parts[1]), m) for m in dec.feed(bytes.fromhex(parts[2]))]
        elif parts[:1] == ["pin"]:
            run.pins.append((int(parts[1]), int(parts[2]), int(parts[3])))
        elif parts[:1] == ["reset"]:
            run.resets.append(int(parts[1]))
        elif parts[:1] == ["probe"]:
            run.probes[int(parts[1])] = [int(x) for x in parts[2:]]
        elif parts[:1] == ["timers"]:
            run.timers[int(parts[1])] = [int(x) for x in parts[2:]]
    assert dec.frames_rejected == 0, dec.last_error
    return run


def heartbeats(start: int, stop: int, every: int = 200, seq: int = 100) -> list[str]:
    times = range(start, stop, every)
    return [send(t, p.Heartbeat(seq=(seq + i) % 256)) for i, t in enumerate(times)]


# ------------------------------------------------------------------ channel map


def test_channel_map_agrees_in_firmware_harness_and_docs() -> None:
    main = (FIRMWARE / "src" / "main.c").read_text()
    start = main.index("OCR[N_CHANNELS] = {")
    table = main[start : main.index("};", start)]
    fw = re.findall(r"&OCR(\d)([ABC])", table)
    assert len(fw) == 12
    sim = (FIRMWARE / "sim" / "tcasim.c").read_text()
    chans = re.findall(r"\{DDR(\w)_, PORT\w_, (\d), 0x\w+, (0x\w+), 0x\w+, \d\}", sim)
    ocr_addr = {  # ATmega2560 data-space addresses of OCRnA/B/C
        ("1", "A"): 0x88, ("1", "B"): 0x8A, ("1", "C"): 0x8C,
        ("3", "A"): 0x98, ("3", "B"): 0x9A, ("3", "C"): 0x9C,
        ("4", "A"): 0xA8, ("4", "B"): 0xAA, ("4", "C"): 0xAC,
        ("5", "A"): 0x128, ("5", "B"): 0x12A, ("5", "C"): 0x12C,
    }  # fmt: skip
    pin_of = {  # OCnX -> port pin (ATmega2560 datasheet, pin configurations)
        ("1", "A"): "PB5", ("1", "B"): "PB6", ("1", "C"): "PB7",
        ("3", "A"): "PE3", ("3", "B"): "PE4", ("3", "C"): "PE5",
        ("4", "A"): "PH3", ("4", "B"): "PH4", ("4", "C"): "PH5",
        ("5", "A"): "PL3", ("5", "B"): "PL4", ("5", "C"): "PL5",
    }  # fmt: skip
    assert [int(a, 16) for _, _, a in chans] == [ocr_addr[t] for t in fw]
    assert [f"P{port}{bit}" for port, bit, _ in chans] == [pin_of[t] for t in fw]
    docs = (ROOT / "docs" / "hardware.md").read_text()
    rows = re.findall(r"^\| (\d+) \| OC(\d)([ABC]) \| (P[A-L]\d) \| (D\d+)", docs, re.M)
    assert [(int(c), (t, x), pin) for c, t, x, pin, _ in rows] == [
        (i, fw[i], pin_of[fw[i]]) for i in range(12)
    ]
    # no default channel (and no channel the host uses unless told) on a pin that the
    # stk500v2 bootloader drives (PB7 = its LED; PE0/PE1 = USART0)
    assert "PB7" not in [pin_of[t] for t in fw[:11]]
    assert pin_of[fw[11]] == "PB7" and config()["PB7_CHANNEL_ENABLE"] == 0


# ------------------------------------------------------------------ simavr


@pytest.mark.firmware
@needs_sim
def test_simavr_every_tca_pin_low_from_reset_and_pb7_never_driven() -> None:
    script = [
        send(300, p.Hello(seq=1)),
        send(320, p.SetCaps(duties=(FULL,) * 12, seq=2)),  # channel 11 stays capped at 0
    ]
    # one channel at a time: the pin of channel k, and only it, follows channel k
    for k in range(12):
        duties = [0] * 12
        duties[k] = FULL
        script.append(send(400 + 20 * k, p.SetPowers(duties=tuple(duties), seq=10 + k)))
        script.append(f"probe {410 + 20 * k}")
    script.append(send(650, p.SetPowers(duties=(0,) * 11 + (FULL,), seq=30)))
    script.append("end 700")
    run = run_sim(script, "pins")

    assert not run.resets
    assert sorted(c for t, c, v in run.pins if t == 0) == list(range(12))
    assert all(v == 0 for t, _, v in run.pins if t == 0)
    # nothing is driven high before the first SET_POWERS arrives (at 400 ms)
    highs = [(t, c) for t, c, v in run.pins if v == 1]
    assert highs and min(t for t, _ in highs) > 400_000
    for k in range(11):
        t_on = 400_000 + 20_000 * k
        rises = run.edges(k, 1)
        assert len(rises) == 1 and t_on < rises[0] < t_on + 5_000, (k, rises)
        lit = [c for c in range(12) if run.level(c, t_on + 10_000)]
        assert lit == [k], (k, lit)
        assert run.probes[t_on // 1000 + 10][k] == 800
    # channel 11 = OC1C = PB7: capped at 0 and never driven, whatever the host asks
    assert run.edges(11, 1) == []
    assert all(probe[11] == 0 for probe in run.probes.values())
    tel = [m for t, m in run.telemetry() if t > 655]
    assert tel and all(m.duties[11] == 0 and p.FaultFlag.DUTY_CAPPED in m.faults for m in tel)


@pytest.mark.firmware
@needs_sim
def test_simavr_stopped_tick_resets_with_outputs_zero() -> None:
    stall_ms = 600
    script = [send(50, p.Hello(seq=1)), send(100, p.SetPowers(duties=(FULL,) * 3, seq=2))]
    script += heartbeats(200, 1200, every=100)
    script += [f"poke {stall_ms} {TCCR0B:#x} 0", "probe 590", "probe 760", "end 1200"]
    run = run_sim(script, "tick")

    assert run.probes[590][:3] == [800] * 3 and all(run.level(c, 590_000) for c in range(3))
    # the tick stops: telemetry stops; the hardware watchdog resets the MCU ~125 ms later
    # (the command watchdog cannot trip without a tick: only the WDT can end this)
    assert len(run.resets) == 1
    reset_us = run.resets[0]
    assert stall_ms * 1000 + 100_000 <= reset_us <= stall_ms * 1000 + 140_000, reset_us
    before = [m.time_ms for t, m in run.telemetry() if t * 1000 < reset_us]
    assert before and max(before) <= stall_ms + 10
    # outputs zero from the reset on, although heartbeats keep arriving
    assert all(run.level(c, reset_us) == 0 for c in range(12))
    assert [(t, c) for t, c, v in run.pins if v == 1 and t >= reset_us] == []
    assert run.probes[760] == [0] * 12
    replies = [(t, m) for t, m in run.msgs if isinstance(m, p.HelloReply)]
    assert len(replies) == 3  # boot, answer to HELLO, boot after the watchdog reset
    assert replies[-1][0] * 1000 >= reset_us
    assert p.ResetCause.WATCHDOG in replies[-1][1].reset_cause
    after = [m for t, m in run.telemetry() if t * 1000 > reset_us]
    assert len(after) > 30  # the tick runs again after the reset
    assert all(m.duties == (0,) * 12 for m in after)
    assert all(p.FaultFlag.HW_WATCHDOG_RESET in m.faults for m in after)


def time_to(limit: float, t0: float, ambient: float, p_w: float, lam: float, c: float) -> float:
    """Time for the first-order model to heat from t0 to ``limit`` at constant power."""
    ss = ambient + p_w / lam
    if ss <= limit:
        return math.inf
    return -(c / lam) * math.log((ss - limit) / (ss - t0))


def preset_time_to_tmax(name: str, duty: float) -> float:
    d = tomllib.loads((PRESETS / f"{name}.toml").read_text())
    tca, sup, env = d["tca"], d["supply"], d["environment"]
    p_w = duty * sup["supply_voltage_V"] ** 2 / tca["resistance_ohm"]
    amb = env["ambient_C"]
    return time_to(
        sup["max_temperature_C"], amb, amb, p_w, tca["conductance_W_per_K"],
        tca["thermal_mass_J_per_K"],
    )  # fmt: skip


@pytest.mark.firmware
@pytest.mark.slow
@needs_sim
def test_simavr_thermal_cut_at_full_duty_with_host_silent_but_heartbeating() -> None:
    cfg = config()
    on = 100
    tenth = 6554  # 10 % on channel 3: its bound settles below the cut level
    script = [
        send(50, p.Hello(seq=1)),
        send(on, p.SetPowers(duties=(FULL, FULL, FULL, tenth), seq=2)),
        *heartbeats(300, 7200),
        send(6000, p.SetPowers(duties=(FULL, FULL, FULL, tenth), seq=3)),  # held: no effect
        send(6100, p.ClearFaults(seq=4)),
        send(6150, p.SetPowers(duties=(FULL, FULL, FULL, tenth), seq=5)),  # flags again
        f"poke 6300 {TCCR0B:#x} 0",  # reset: the bound must survive it
        send(6700, p.SetPowers(duties=(FULL, FULL, FULL, tenth), seq=6)),
        "probe 6750",
        "end 7200",
    ]
    run = run_sim(script, "thermal")

    # the prediction from the compiled-in worst case (config.h), closed form
    ocr = round(FULL * 0.8 * 1000 / 65535)  # HARD_DUTY_CAP 52428 -> OCR 800 of 1000
    frac = ocr / cfg["PWM_TOP"]
    lam = cfg["THERM_LAMBDA_MIN_UW_PER_K"] * 1e-6
    p_full = (cfg["THERM_V_MAX_MV"] * 1e-3) ** 2 / (cfg["THERM_R_MIN_MOHM"] * 1e-3)
    amb = cfg["THERM_T_AMB_MAX_C"]
    t_cut_c = cfg["THERM_T_MAX_C"] - cfg["THERM_MARGIN_K"]
    c_min = cfg["THERM_C_MIN_MJ_PER_K"] * 1e-3
    t_pred = time_to(t_cut_c, cfg["THERM_BOOT_C"], amb, frac * p_full, lam, c_min)
    # the worst plausible TCA (all worst cases at once) would reach T_max only later
    t_worst = time_to(cfg["THERM_T_MAX_C"], amb, amb, frac * p_full, lam, c_min)

    for ch in range(3):
        rises, falls = run.edges(ch, 1), run.edges(ch, 0)
        assert len(rises) == 1 and on * 1000 < rises[0] < on * 1000 + 5000
        t_cut = (falls[0] - rises[0]) / 1e6
        assert abs(t_cut - t_pred) <= 0.03, (ch, t_cut, t_pred)
        assert t_cut < t_worst
        # ...and well before the presets' own model reaches T_max at the 80 % cap
        for preset in ("calibrated", "paper"):
            assert t_cut < 0.5 * preset_time_to_tmax(preset, 0.8), preset
    # channel 3 at 10 % is not cut; nothing else tripped while the heartbeats arrived
    cut_us = run.edges(0, 0)[0]
    assert run.level(3, cut_us + 500_000) == 1
    tel = run.telemetry()
    pre = [m for t, m in tel if t * 1000 < cut_us - 20_000 and t > on + 20]
    post = [m for t, m in tel if cut_us + 20_000 < t * 1000 < 6_000_000]
    assert pre and all(p.FaultFlag.THERMAL_LIMIT not in m.faults for m in pre)
    assert post and all(
        p.FaultFlag.THERMAL_LIMIT in m.faults
        and m.duties[:4] == (0, 0, 0, 6554)
        and p.FaultFlag.WATCHDOG_TRIPPED not in m.faults
        for m in post
    )
    # a new command does not re-power a held channel; after CLEAR_FAULTS the next
    # request for it raises THERMAL_LIMIT again
    acks = [t for t, m in run.msgs if isinstance(m, p.Ack) and m.acked_seq == 4]
    assert len(acks) == 1
    between = [m for t, m in tel if acks[0] + 2 < t < 6150]
    again = [m for t, m in tel if 6160 < t < 6300]
    assert between and all(p.FaultFlag.THERMAL_LIMIT not in m.faults for m in between)
    assert again and all(
        p.FaultFlag.THERMAL_LIMIT in m.faults and m.duties[:3] == (0, 0, 0) for m in again
    )
    assert all(not run.edges(ch, 1)[1:] for ch in range(3))
    # the bound survives the watchdog reset (.noinit): still held after the reboot
    assert len(run.resets) == 1 and 6_400_000 < run.resets[0] < 6_450_000
    boot = [m for t, m in tel if t * 1000 > run.resets[0]]
    assert boot and all(p.FaultFlag.THERMAL_LIMIT in m.faults for m in boot)
    assert run.probes[6750][:4] == [0, 0, 0, 100]
    print(
        f"device cut at 80 % duty after {t_cut:.3f} s (closed form {t_pred:.3f} s; worst "
        f"plausible TCA at T_max after {t_worst:.2f} s; calibrated preset "
        f"{preset_time_to_tmax('calibrated', 0.8):.2f} s, paper "
        f"{preset_time_to_tmax('paper', 0.8):.2f} s)"
    )
