"""Firmware checks: host-compiled C unit test (needs gcc), AVR build and simavr run
(need avr-gcc / simavr, marked ``firmware``)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tcawrist.hardware import protocol as p
from tcawrist.hardware.n100 import N100Ahrs, encode_n100

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"
HAVE_MAKE = shutil.which("make") is not None


def _make(*targets: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["make", "-C", str(FIRMWARE), *targets],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.mark.skipif(not (HAVE_MAKE and shutil.which("gcc")), reason="needs make and gcc")
def test_c_host_unit_test_passes_vectors_and_fuzz() -> None:
    res = _make("test")
    assert res.returncode == 0, res.stdout + res.stderr
    assert re.search(r"^OK: \d+ checks, 0 failures$", res.stdout, re.M), res.stdout
    m = re.search(r"vectors: (\d+) messages, (\d+) invalid frames", res.stdout)
    assert m and int(m.group(1)) >= 10 and int(m.group(2)) >= 10
    for name in ("proto", "n100"):
        m = re.search(rf"fuzz {name}: (\d+) cases", res.stdout)
        assert m and int(m.group(1)) >= 100_000, res.stdout


@pytest.mark.firmware
@pytest.mark.skipif(shutil.which("avr-gcc") is None, reason="needs avr-gcc")
def test_avr_build_fits() -> None:
    res = _make("all")
    assert res.returncode == 0, res.stdout + res.stderr
    assert (FIRMWARE / "build" / "tcawrist.hex").stat().st_size > 0
    m = re.search(
        r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+\S*tcawrist\.elf", res.stdout, re.M
    )
    assert m, res.stdout
    text, data, bss = map(int, m.groups())
    assert text + data < 256 * 1024 - 8 * 1024  # leave the bootloader section
    assert data + bss < 8 * 1024 - 1024  # keep >= 1 KiB of SRAM for the stack


# ---------------------------------------------------------------- simavr


def _run_sim(script: list[str]) -> tuple[list[tuple[int, p.Message]], dict[int, list[int]]]:
    res = _make("sim")
    assert res.returncode == 0, res.stdout + res.stderr
    path = FIRMWARE / "build" / "sim_script.txt"
    script = sorted(script, key=lambda line: int(line.split()[1]))  # harness needs time order
    path.write_text("\n".join(script) + "\n")
    out = subprocess.run(
        [str(FIRMWARE / "build" / "tcasim"), str(FIRMWARE / "build" / "tcawrist.elf"), str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    msgs: list[tuple[int, p.Message]] = []
    probes: dict[int, list[int]] = {}
    dec = p.Decoder()
    for line in out.splitlines():
        parts = line.split()
        if parts[:1] == ["rx"]:
            msgs += [(int(parts[1]), m) for m in dec.feed(bytes.fromhex(parts[2]))]
        elif parts[:1] == ["probe"]:
            probes[int(parts[1])] = [int(x) for x in parts[2:]]
    assert dec.frames_rejected == 0, dec.last_error
    return msgs, probes


@pytest.mark.firmware
@pytest.mark.skipif(
    shutil.which("avr-gcc") is None or not Path("/usr/include/simavr/sim_avr.h").exists(),
    reason="needs avr-gcc and libsimavr-dev",
)
def test_simavr_handshake_powers_watchdog_and_faults() -> None:
    def send(ms: int, msg: p.Message) -> str:
        return f"send {ms} {p.encode(msg).hex()}"

    ahrs = N100Ahrs(
        roll=0.25,
        pitch=-0.5,
        heading=1.0,
        quaternion=(0.5, 0.5, -0.5, 0.5),
        timestamp_us=777,
        seq=1,
    )
    duties = (65535, 32768, 1000) + (0,) * 9
    garbage = p.cobs_encode(b"\x01\x02\x09\x00\xab\xcd") + b"\x00"  # CRC wrong
    script = [send(50, p.Hello(seq=1)), send(100, p.SetPowers(duties=duties, seq=2))]
    script += [f"imu {t} {encode_n100(ahrs).hex()}" for t in range(60, 420, 10)]
    script += [
        "probe 150",
        send(300, p.Heartbeat(seq=3)),
        "probe 350",
        "probe 760",
        "probe 880",
        send(950, p.SetPowers(duties=(1000,), seq=4)),
        "probe 990",
        f"send 1000 {garbage.hex()}",
        "probe 1050",
        send(1060, p.SetPowers(duties=(0,) * 10 + (65535, 65535), seq=5)),
        "probe 1075",
        send(1080, p.Stop(seq=6)),
        "probe 1095",
        send(1100, p.ClearFaults(seq=7)),
        send(1120, p.SetPowers(duties=(0,) * 13, seq=8)),  # 13 > 12 channels
        "end 1150",
    ]
    msgs, probes = _run_sim(script)

    replies = [m for _, m in msgs if isinstance(m, p.HelloReply)]
    assert len(replies) == 2  # boot announcement + answer to HELLO
    hello = replies[-1]
    assert hello.protocol_version == p.PROTOCOL_VERSION and hello.n_channels == 12
    assert (hello.cmd_timeout_ms, hello.max_duty, hello.telemetry_period_ms) == (500, 52428, 10)

    tel = [(m.time_ms, m) for _, m in msgs if isinstance(m, p.Telemetry)]  # device clock
    assert len(tel) > 80
    # outputs are zero before the first command
    assert all(m.duties == (0,) * 12 for t, m in tel if t < 100)
    # 65535 is clamped to the 80 % hard cap; OCR = duty * 1000 / 65535
    on = [m for t, m in tel if 110 <= t <= 750]
    assert on and all(m.duties[:3] == (52428, 32768, 1000) for m in on)
    assert all(p.FaultFlag.DUTY_CAPPED in m.faults for m in on)
    assert all(p.FaultFlag.WATCHDOG_TRIPPED not in m.faults for m in on)
    assert probes[150][:4] == [800, 500, 15, 0] and probes[350][:3] == [800, 500, 15]
    assert probes[760][:3] == [800, 500, 15]  # 460 ms after the heartbeat: still on
    # IMU attitude is forwarded while frames arrive
    imu = [m for t, m in tel if 100 <= t <= 400]
    assert all(
        m.quaternion == (0.5, 0.5, -0.5, 0.5)
        and m.euler == (0.25, -0.5, 1.0)
        and m.imu_timestamp_us == 777
        and m.imu_age_ms <= 20
        for m in imu
    )
    assert all(p.FaultFlag.IMU_STALE not in m.faults for m in imu)
    assert all(p.FaultFlag.IMU_STALE in m.faults for t, m in tel if t > 600)
    # command watchdog: > 500 ms after the last heartbeat everything is zero
    assert probes[880] == [0] * 12
    off = [m for t, m in tel if 805 <= t < 950]
    assert off and all(
        m.duties == (0,) * 12 and p.FaultFlag.WATCHDOG_TRIPPED in m.faults for m in off
    )
    # a new command re-applies power (flag stays latched), a bad frame zeroes it
    assert probes[990][0] == 15
    assert probes[1050] == [0] * 12
    err = [m for t, m in tel if 1005 <= t < 1100]
    assert err and all(p.FaultFlag.PROTOCOL_ERROR in m.faults and m.rx_rejected == 1 for m in err)
    # channel 10 (OC1B) works; channel 11 (OC1C = PB7, the bootloader's LED pin) is
    # disabled: capped at 0. STOP zeroes and is acknowledged
    assert probes[1075][10] == 800 and probes[1075][:10] == [0] * 10 and probes[1075][11] == 0
    assert probes[1095] == [0] * 12
    acks = [m for _, m in msgs if isinstance(m, p.Ack)]
    assert [(a.acked_seq, a.acked_type) for a in acks] == [
        (6, p.MsgType.STOP),
        (7, p.MsgType.CLEAR_FAULTS),
    ]
    # CLEAR_FAULTS leaves only the live IMU_STALE bit
    cleared = [m for t, m in tel if 1105 <= t < 1120]
    assert cleared and all(m.faults == p.FaultFlag.IMU_STALE for m in cleared)
    # too many channels: NAK BAD_CHANNEL_COUNT for seq 8, protocol error latched
    naks = [m for _, m in msgs if isinstance(m, p.Nak)]
    assert [(n.code, n.nak_seq) for n in naks] == [
        (p.NakCode.BAD_CRC, 9),
        (p.NakCode.BAD_CHANNEL_COUNT, 8),
    ]
    last = tel[-1][1]
    assert last.duties == (0,) * 12 and last.last_rx_seq == 8
    assert p.FaultFlag.PROTOCOL_ERROR in last.faults
    # every device frame carries the next device sequence number
    seqs = [m.seq for _, m in msgs]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
