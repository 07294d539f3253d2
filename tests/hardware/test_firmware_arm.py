"""The arm's IMUs on the firmware, in simavr: CONFIGURE(n_imus = 3) makes the firmware read
the N100s on Serial2 and Serial3 besides Serial1 and forward them in IMU_TELEMETRY after
every TELEMETRY; IMU_STALE then covers every configured IMU."""

from __future__ import annotations

import pytest
from test_firmware_safety import needs_sim, run_sim, send

from tcawrist.hardware import protocol as p
from tcawrist.hardware.n100 import N100Ahrs, encode_n100

QUATS = ((1.0, 0.0, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5), (0.0, 0.0, 0.0, 1.0))


def _frames(kind: str, q: tuple[float, ...], t0: int, t1: int, ts: int) -> list[str]:
    ahrs = N100Ahrs(quaternion=q, timestamp_us=ts, seq=7)
    return [f"{kind} {t} {encode_n100(ahrs).hex()}" for t in range(t0, t1, 10)]


@pytest.mark.firmware
@needs_sim
def test_simavr_three_imus_forwarded_and_each_one_checked_for_staleness() -> None:
    script = [
        send(20, p.Hello(seq=1)),
        send(150, p.Configure(fan_mask=0, n_imus=4, seq=2)),  # the Mega has 3 IMU ports
        send(160, p.Configure(fan_mask=0, n_imus=3, seq=3)),
        "end 520",
    ]
    script += _frames("imu", QUATS[0], 30, 520, 111)
    script += _frames("imu2", QUATS[1], 30, 520, 222)
    script += _frames("imu3", QUATS[2], 30, 330, 333)  # module 3's IMU stops at 330 ms
    run = run_sim(script, "arm_imus")

    naks = [(m.nak_seq, m.code) for _, m in run.msgs if isinstance(m, p.Nak)]
    assert naks == [(2, p.NakCode.BAD_VALUE)]
    acks = [m.acked_seq for _, m in run.msgs if isinstance(m, p.Ack)]
    assert acks == [3]
    tel = run.telemetry()
    imus = [(ms, m) for ms, m in run.msgs if isinstance(m, p.ImuTelemetry)]
    # one IMU until CONFIGURE: no IMU_TELEMETRY, IMU 1 fresh
    assert all(m.time_ms >= 160 for _, m in imus)
    assert all(p.FaultFlag.IMU_STALE not in m.faults for _, m in tel if 60 < m.time_ms < 160)
    # then IMUs 2 and 3 after every TELEMETRY (never seen until their next frame: they
    # were not parsed before), with their own quaternion and time stamp
    first = imus[0][1]
    assert first.indices == (1, 2) and first.ages_ms == (65535, 65535)
    live = [m for _, m in imus if 190 <= m.time_ms <= 330]
    assert live and all(m.indices == (1, 2) and m.quaternions == QUATS[1:]
                        and m.timestamps_us == (222, 333) and max(m.ages_ms) <= 20
                        for m in live)
    # (simavr 1.6 runs the USART without U2X, at half the 250000 baud: TELEMETRY and
    # IMU_TELEMETRY, 147 bytes per 10 ms, exceed its 125 bytes and some frames are dropped
    # whole by the TX ring; the Mega at 250000 baud carries them with 40 % to spare)
    times = sorted(m.time_ms for _, m in imus)
    assert max(b - a for a, b in zip(times, times[1:], strict=False)) <= 30
    assert all(m.quaternion == QUATS[0] for _, m in tel if 60 < m.time_ms)
    fresh = [m for _, m in tel if 190 <= m.time_ms <= 330]
    assert fresh and all(p.FaultFlag.IMU_STALE not in m.faults for m in fresh)
    # module 3's IMU silent for > 100 ms: IMU_STALE, its age grows, IMUs 1 and 2 stay fresh
    late = [m for _, m in imus if m.time_ms >= 460]
    assert late and all(m.ages_ms[1] > 100 and m.ages_ms[0] <= 20 for m in late)
    assert all(p.FaultFlag.IMU_STALE in m.faults for _, m in tel if m.time_ms >= 460)
