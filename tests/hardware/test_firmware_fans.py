"""Fans on the firmware, in simavr: CONFIGURE switches a timer to 25 kHz fan PWM, SET_FANS
sets the duty (pin on-fraction = 1 - duty through the open-drain buffer), the tachometer is
counted, and every way the outputs go to zero (command watchdog, a rejected frame, a reset)
leaves the fan pins low: heaters off, fans at full speed.

The harness and its helpers are those of ``test_firmware_safety.py``.
"""

from __future__ import annotations

import pytest
from test_firmware_safety import TCCR0B, needs_sim, run_sim, send

from tcawrist.hardware import protocol as p

FULL = 65535
GARBAGE = p.cobs_encode(b"\x01\x08\x09\x00\xab\xcd") + b"\x00"  # CRC wrong
FANS = 0x0038  # channels 3, 4, 5 (Timer 3)
#: TCCRnB of a heater timer (mode 10, clk/8) and of a fan timer (mode 10, clk/1)
HEATER_CLK, FAN_CLK = 0x12, 0x11


def _timers(out_line: list[int]) -> dict[str, tuple[int, int]]:
    icr, tccrb = out_line[:4], out_line[4:]
    return dict(zip(("ch0-2", "ch3-5", "ch6-8", "ch9-11"), zip(icr, tccrb, strict=True),
                    strict=True))


@pytest.mark.firmware
@needs_sim
def test_simavr_fans_go_to_full_speed_when_the_command_watchdog_trips() -> None:
    """The short form of the policy (the slow test below has every path)."""
    script = [
        send(20, p.Hello(seq=1)),
        send(40, p.Configure(fan_mask=FANS, n_imus=1, seq=2)),
        send(60, p.SetPowers(duties=(FULL,) * 3, seq=3)),
        send(70, p.SetFans(duties=(0, 0, 0), seq=4)),
        "probe 90",
        "probe 560",
        "probe 590",
        "end 600",
    ]
    run = run_sim(script, "fans_short")
    # heaters on, fans held at their lowest speed (pin on for the whole period)
    assert run.probes[90][:6] == [800, 800, 800, 320, 320, 320]
    assert run.probes[560][:6] == [800, 800, 800, 320, 320, 320]
    # 500 ms after the last command (at 70 ms): heaters off, fan pins low = full speed
    assert run.probes[590] == [0] * 12
    assert all(run.level(c, 590_000) == 0 for c in range(12))
    last = [m for _, m in run.msgs if isinstance(m, p.FanTelemetry)][-1]
    assert last.duties == (FULL,) * 3


@pytest.mark.firmware
@pytest.mark.slow
@needs_sim
def test_simavr_fans_pwm_tach_and_fans_on_when_the_host_is_lost() -> None:
    script = [
        send(50, p.Hello(seq=1)),
        send(100, p.Configure(fan_mask=FANS, n_imus=1, seq=2)),
        "timers 120",
        send(150, p.SetPowers(duties=(FULL,) * 6, seq=3)),  # 3..5 are fans: ignored
        "probe 170",
        send(200, p.SetFans(duties=(0, 32768, FULL), seq=4)),
        "probe 220",
        # tach: 100 Hz on PK0 (channel 3) = 3000 rpm, 50 Hz on PK1 (channel 4) = 1500 rpm
        "square 200 K 0 100 1300",
        "square 200 K 1 50 1300",
        send(400, p.Heartbeat(seq=5)),
        send(600, p.Heartbeat(seq=6)),
        "probe 1050",  # 450 ms after the last heartbeat: still commanded
        "probe 1150",  # the command watchdog has tripped (600 + 500 ms)
        send(1200, p.SetFans(duties=(0, 0, 0), seq=7)),
        "probe 1210",
        f"send 1250 {GARBAGE.hex()}",
        "probe 1260",
        send(1300, p.Configure(fan_mask=FANS | 0x1, n_imus=1, seq=8)),  # ch 0 cannot be a fan
        send(1320, p.SetFans(duties=(0, 0), seq=9)),  # 2 duties for 3 fans
        send(1340, p.SetFans(duties=(0, 0, 0), seq=10)),
        "probe 1350",
        f"poke 1400 {TCCR0B:#x} 0",  # stopped tick: the hardware watchdog resets the MCU
        "probe 1600",
        "timers 1600",
        send(1620, p.Hello(seq=11)),
        send(1640, p.Configure(fan_mask=FANS, n_imus=1, seq=12)),
        send(1660, p.Configure(fan_mask=0, n_imus=1, seq=13)),
        "timers 1680",
        send(1700, p.SetPowers(duties=(0, 0, 0, FULL), seq=14)),
        "probe 1720",
        "end 1750",
    ]
    run = run_sim(script, "fans")
    timers = {int(k): _timers(v) for k, v in run.timers.items()}

    # CONFIGURE: ACKed; Timer 3 at 25 kHz (16 MHz / (2 * 320)), the others stay at 1 kHz
    acks = [(m.acked_seq, m.acked_type) for _, m in run.msgs if isinstance(m, p.Ack)]
    assert (2, p.MsgType.CONFIGURE) in acks and (12, p.MsgType.CONFIGURE) in acks
    t = timers[120]
    assert t["ch3-5"] == (320, FAN_CLK)
    assert t["ch0-2"] == t["ch6-8"] == t["ch9-11"] == (1000, HEATER_CLK)
    assert 16e6 / (2 * t["ch3-5"][0]) == 25_000
    # heaters 0..2 at the hard cap; the fan channels are not heaters (DUTY_CAPPED), at full
    # speed after CONFIGURE: pin low
    assert run.probes[170][:6] == [800, 800, 800, 0, 0, 0]
    tel = run.telemetry()
    assert all(m.duties[3:6] == (0, 0, 0) for ms, m in tel if ms < 1650)
    # fan duty d -> OCR = (1 - d) * 320: 0 -> 320 (pin always on: buffer on, fan slowest)
    assert run.probes[220][3:6] == [320, 160, 0]
    assert run.level(3, 210_000) == 1 and run.level(5, 210_000) == 0
    # FAN_TELEMETRY after every TELEMETRY: applied duty and tach
    fans = [(ms, m) for ms, m in run.msgs if isinstance(m, p.FanTelemetry)]
    assert fans and all(m.fan_mask == FANS for _, m in fans)
    steady = [m for ms, m in fans if 800 <= ms <= 1090]
    assert steady and all(m.duties == (0, 32768, FULL) for m in steady)
    # the tach window is 500 ms from CONFIGURE (100 ms): 600..1100 ms is all pulses
    window = [m for _, m in fans if 1110 <= m.time_ms < 1400]
    assert window and all(m.rpm == (3000, 1500, 0) for m in window)
    fan_times = {m.time_ms for _, m in fans}
    assert {m.time_ms for _, m in tel if 110 < m.time_ms < 1400} <= fan_times
    # the host is lost: heaters zero and every fan at full speed (pins low)
    assert run.probes[1050][:6] == [800, 800, 800, 320, 160, 0]
    assert run.probes[1150][:6] == [0, 0, 0, 0, 0, 0]
    assert all(run.level(c, 1_150_000) == 0 for c in range(12))
    lost = [m for ms, m in fans if 1110 <= ms < 1200]
    assert lost and all(m.duties == (FULL,) * 3 for m in lost)
    trip = [m for ms, m in tel if 1110 <= ms < 1200]
    assert trip and all(p.FaultFlag.WATCHDOG_TRIPPED in m.faults for m in trip)
    # a rejected frame zeroes the outputs: fans back at full speed
    assert run.probes[1210][3:6] == [320, 320, 320]
    assert run.probes[1260][3:6] == [0, 0, 0]
    # a fan mask outside FAN_ALLOWED_MASK and a wrong fan count are NAKed (outputs zero,
    # the configuration kept)
    naks = [(m.nak_seq, m.code) for _, m in run.msgs if isinstance(m, p.Nak)]
    assert (8, p.NakCode.BAD_VALUE) in naks and (9, p.NakCode.BAD_CHANNEL_COUNT) in naks
    assert run.probes[1350][3:6] == [320, 320, 320]
    # a reset (stopped tick -> hardware watchdog): the configuration is gone, every pin
    # low (fans at full speed), Timer 3 back in heater mode, no FAN_TELEMETRY
    assert len(run.resets) == 1 and 1_500_000 < run.resets[0] < 1_560_000
    reset_us = run.resets[0]
    assert all(run.level(c, reset_us + 1) == 0 for c in range(12))
    assert run.probes[1600] == [0] * 12
    assert timers[1600]["ch3-5"] == (1000, HEATER_CLK)
    assert not [1 for ms, _ in fans if reset_us / 1000 < ms < 1640]
    # CONFIGURE(0) returns the timer to 1 kHz heater PWM: channel 3 is a heater again
    assert timers[1680]["ch3-5"] == (1000, HEATER_CLK)
    assert run.probes[1720][3] == 800


@pytest.mark.firmware
@needs_sim
def test_simavr_a_fan_timer_holds_its_other_channels_at_zero() -> None:
    """One fan on channel 3 takes Timer 3 to 25 kHz: channels 4 and 5 share that timer and
    are no heaters while it does, whatever SET_POWERS asks (a TCA there would get no hard
    cap and no thermal bound)."""
    script = [
        send(20, p.Hello(seq=1)),
        send(40, p.Configure(fan_mask=0x0008, n_imus=1, seq=2)),
        send(60, p.SetPowers(duties=(FULL,) * 6, seq=3)),
        "probe 90",
        "end 120",
    ]
    run = run_sim(script, "fan_timer_mates")
    assert run.probes[90][:3] == [800, 800, 800]  # Timer 4 heaters: full on
    assert run.probes[90][4:6] == [0, 0]  # Timer 3's other channels: held off
