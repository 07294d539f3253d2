"""Fans in the emulator, driven in-process (no pty): the emulated firmware's CONFIGURE /
SET_FANS / FAN_TELEMETRY, the fans-on safety policy, the fan model's cooling on the twin and
the stalled-fan fault."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist.hardware import protocol as proto
from tcawrist.hardware.emulator import TICK_S, Emulator, EmulatorConfig
from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep
from tcawrist.params import FanParams, FanPlacement, load

FULL = proto.DUTY_FULL_SCALE
FANS = 0x0038  # channels 3, 4, 5


def _emu(**kw: object) -> Emulator:
    cfg = dict(params="calibrated", fan_channels=(3, 4, 5))
    cfg.update(kw)
    return Emulator(EmulatorConfig(**cfg))  # type: ignore[arg-type]


def _sent(emu: Emulator) -> list[proto.Message]:
    """Frames the emulated device queued (and forget them)."""
    out = [m for _, f in emu.outq for m in proto.Decoder().feed(f)]
    emu.outq.clear()
    return out


def _run(emu: Emulator, t0: float, seconds: float, keepalive: bool = True) -> float:
    """Tick for ``seconds`` of emulated time (a heartbeat every 100 ms if ``keepalive``)."""
    n = int(round(seconds / TICK_S))
    k0 = int(round(t0 / TICK_S))
    for k in range(k0 + 1, k0 + n + 1):
        if keepalive and k % 10 == 0:
            emu.handle(proto.Heartbeat(), k * TICK_S)
        emu.tick(k * TICK_S)
    return (k0 + n) * TICK_S


def test_configure_set_fans_and_fans_full_when_the_host_is_lost() -> None:
    emu = _emu()
    emu.handle(proto.Configure(fan_mask=0x0039, seq=1), 0.0)  # channel 0 cannot be a fan
    emu.handle(proto.Configure(fan_mask=FANS, n_imus=4, seq=2), 0.0)
    emu.handle(proto.Configure(fan_mask=FANS, seq=3), 0.0)
    emu.handle(proto.SetFans(duties=(0, 0), seq=4), 0.0)  # 2 duties for 3 fans
    emu.handle(proto.Configure(fan_mask=0x0008, seq=5), 0.0)  # fan on 3: 4 and 5 are off
    emu.handle(proto.SetPowers(duties=(1000,) * 6, seq=6), 0.0)
    sent = _sent(emu)
    naks = [(m.nak_seq, m.code) for m in sent if isinstance(m, proto.Nak)]
    assert naks == [(1, proto.NakCode.BAD_VALUE), (2, proto.NakCode.BAD_VALUE),
                    (4, proto.NakCode.BAD_CHANNEL_COUNT)]
    assert [m.acked_seq for m in sent if isinstance(m, proto.Ack)] == [3, 5]
    fw = emu.fw
    assert fw.duties[:6] == [1000, 1000, 1000, 0, 0, 0]
    assert fw.faults & proto.FaultFlag.DUTY_CAPPED
    emu.handle(proto.Configure(fan_mask=FANS, seq=7), 0.0)
    assert fw.duties == [0] * 12 and not fw.armed  # CONFIGURE zeroes the heaters
    emu.handle(proto.SetPowers(duties=(2000, 0, 0, 9999), seq=8), 0.0)
    emu.handle(proto.SetFans(duties=(0, 100, 200), seq=9), 0.0)
    assert fw.duties[:4] == [2000, 0, 0, 0]  # SET_POWERS does not drive a fan
    emu.tick(TICK_S)
    fan_tel = [m for m in _sent(emu) if isinstance(m, proto.FanTelemetry)]
    assert fan_tel[-1].fan_mask == FANS and fan_tel[-1].duties == (0, 100, 200)
    # no command for 500 ms: heaters off, fans at full speed
    _run(emu, TICK_S, 0.6, keepalive=False)
    assert fw.duties == [0] * 12 and fw.fan_duties[3:6] == [FULL] * 3
    last = [m for m in _sent(emu) if isinstance(m, proto.FanTelemetry)][-1]
    assert last.duties == (FULL,) * 3
    # a rejected frame, STOP and HELLO zero the outputs the same way
    for msg in (proto.Stop(seq=10), proto.Hello(seq=11)):
        emu.handle(proto.SetFans(duties=(0, 0, 0), seq=12), 1.0)
        emu.handle(msg, 1.0)
        assert fw.fan_duties[3:6] == [FULL] * 3
    # a reset forgets the configuration: no fan telemetry, the channels are heaters again
    emu.boot(1.0, int(proto.ResetCause.EXTERNAL))
    emu._finish_boot(1.3)  # noqa: SLF001 - the boot HELLO_REPLY
    emu.tick(1.31)
    assert emu.fw.fan_mask == 0
    assert not [m for m in _sent(emu) if isinstance(m, proto.FanTelemetry)]


def _fan_model(count: int = 3) -> FanModel:
    fp = FanParams()
    placement = FanPlacement.PER_TCA if count == 3 else FanPlacement.SHARED
    return FanModel(fp.max_gain, fp.exponent, fp.spin_up_s, fp.power_W, placement)


def test_fan_cooling_on_the_twin_follows_the_fan_model() -> None:
    """1.2 W on every TCA for 20 s (below the device bound's cut) with the fans at full,
    half and zero duty, from rest: each TCA's temperature is the fan model's (lambda (1 +
    g_max s^m), spin-up lag) within 0.02 K."""
    emu = _emu()
    p_max = emu.p_max
    duty = round(1.2 / p_max * FULL)
    emu.handle(proto.Configure(fan_mask=FANS, seq=1), 0.0)
    emu.handle(proto.SetPowers(duties=(duty,) * 3, seq=2), 0.0)
    emu.handle(proto.SetFans(duties=(FULL, 32768, 0), seq=3), 0.0)
    _run(emu, 0.0, 20.0)
    T = emu.plant.temperatures
    k = int(round(20.0 / TICK_S))
    power = np.full((k, 3), duty / FULL * p_max)
    v = np.tile([1.0, 32768 / FULL, 0.0], (k, 1))
    step = ThermalStep.of(load("calibrated"), TICK_S)
    ref = simulate_thermal(step, _fan_model(), power, v, np.full(3, step.ambient))
    np.testing.assert_allclose(T, ref.T[-1], atol=0.02)
    # the full fan cools most; the fan at duty 0 is the still-air TCA
    assert T[0] < T[1] - 1.0 < T[2] - 2.0
    assert emu.fw.duties[:3] == [duty] * 3  # never cut by the device bound
    none = simulate_thermal(step, None, power, None, np.full(3, step.ambient))
    assert T[2] == pytest.approx(none.T[-1][2], abs=0.02)
    # tach: s * fan_max_rpm over the last 500 ms window
    assert emu.fan_rpm[0] == pytest.approx(3000, abs=2)
    assert emu.fan_rpm[1] == pytest.approx(3000 * 32768 / FULL, abs=2)
    assert emu.fan_rpm[2] == 0


def test_wired_fans_run_at_full_speed_when_the_host_does_not_configure_them() -> None:
    """Pin low (heater mode, duty 0): the buffer is off, the fan's pull-up runs it full."""
    emu = _emu(fan_channels=(9,))
    duty = round(1.2 / emu.p_max * FULL)
    emu.handle(proto.SetPowers(duties=(duty, 0, 0), seq=1), 0.0)
    _run(emu, 0.0, 5.0)
    assert emu.fan_speed[0] == pytest.approx(1.0, abs=1e-4)  # spun up from rest
    k = int(round(5.0 / TICK_S))
    step = ThermalStep.of(load("calibrated"), TICK_S)
    power = np.tile([duty / FULL * emu.p_max, 0.0, 0.0], (k, 1))
    ref = simulate_thermal(step, _fan_model(1), power, np.ones((k, 1)), np.full(3, 25.0))
    assert emu.plant.temperatures[0] == pytest.approx(ref.T[-1][0], abs=0.02)


def test_stalled_fan_stops_cooling_and_reads_zero_rpm() -> None:
    emu = _emu(fan_stall_after_s=0.5, fan_stall_index=1)
    duty = round(1.2 / emu.p_max * FULL)
    emu.handle(proto.Configure(fan_mask=FANS, seq=1), 0.0)
    emu.handle(proto.SetPowers(duties=(duty,) * 3, seq=2), 0.0)
    emu.handle(proto.SetFans(duties=(FULL,) * 3, seq=3), 0.0)
    _run(emu, 0.0, 10.0)
    tel = [m for m in _sent(emu) if isinstance(m, proto.FanTelemetry)]
    assert tel[-1].duties == (FULL,) * 3  # commanded full ...
    assert tel[-1].rpm[1] == 0 and tel[-1].rpm[0] == tel[-1].rpm[2] == pytest.approx(3000, abs=2)
    assert emu.fan_speed[1] == 0.0
    T = emu.plant.temperatures
    assert T[1] > T[0] + 1.0 and T[0] == pytest.approx(T[2], abs=1e-9)


def test_fan_options_are_checked() -> None:
    with pytest.raises(ValueError, match="one \\(shared\\) or three"):
        EmulatorConfig(fan_channels=(3, 4))
    with pytest.raises(ValueError, match="is a TCA channel"):
        EmulatorConfig(fan_channels=(0,))
    with pytest.raises(ValueError, match="no fan_channels to stall"):
        EmulatorConfig(fan_stall_after_s=1.0)
    with pytest.raises(ValueError, match="fan_stall_index"):
        EmulatorConfig(fan_channels=(9,), fan_stall_index=1)
