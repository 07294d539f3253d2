"""Seeded fuzzing of both Python parsers (>= 100,000 frames each).

Oracles: (1) the parsers never raise; (2) frames mutated in a way that is
guaranteed to be invalid (1-3 bit flips under a CRC-16 of Hamming distance 4,
truncation) are always rejected; (3) anything accepted re-encodes to exactly the
bytes it was decoded from, i.e. only genuinely valid frames get through;
(4) valid frames interleaved with garbage all come out intact.
"""

from __future__ import annotations

import random

import numpy as np

from tcawrist.hardware import n100, protocol
from tcawrist.hardware.protocol import Decoder, cobs_encode, encode, encode_body

N_CASES = 100_000


def _random_message(rnd: random.Random) -> protocol.Message:
    kind = rnd.randrange(10)
    seq = rnd.randrange(256)
    duties = tuple(
        rnd.choice((0, 1, 256, rnd.randrange(65536)))
        for _ in range(rnd.randrange(protocol.MAX_CHANNELS + 1))
    )
    if kind == 0:
        return protocol.SetPowers(duties=duties, seq=seq)
    if kind == 1:
        return protocol.SetCaps(duties=duties, seq=seq)
    if kind == 2:
        return protocol.Telemetry(
            time_ms=rnd.randrange(2**32),
            faults=rnd.randrange(256),
            imu_timestamp_us=rnd.randrange(-(2**63), 2**63),
            quaternion=(rnd.choice((0.0, 0.5, -1.0)), 0.0, 0.25, 0.0),
            duties=duties,
            seq=seq,
        )
    if kind == 3:
        return protocol.HelloReply(
            firmware_version=(0, rnd.randrange(256), 0),
            n_channels=12,
            max_duty=rnd.randrange(65536),
            seq=seq,
        )
    if kind == 4:
        return protocol.Ack(acked_seq=rnd.randrange(256), acked_type=2, seq=seq)
    if kind == 5:
        return protocol.Nak(nak_seq=rnd.randrange(256), nak_type=2, code=1, seq=seq)
    return (protocol.Hello, protocol.Heartbeat, protocol.Stop, protocol.ClearFaults)[kind - 6](
        seq=seq
    )


def _check_accepted(msgs: list[protocol.Message], data: bytes) -> None:
    segments = set(data.split(b"\x00"))
    for m in msgs:
        assert encode(m)[:-1] in segments, f"accepted a frame that is not valid: {m}"


def test_fuzz_protocol_decoder() -> None:
    rnd = random.Random(20240501)
    pool = [_random_message(rnd) for _ in range(2000)]
    bodies = [encode_body(m) for m in pool]
    frames = [encode(m) for m in pool]
    dec = Decoder()
    must_reject = rejected_ok = valid = valid_ok = 0
    for _ in range(N_CASES):
        i = rnd.randrange(len(pool))
        kind = rnd.randrange(6)
        if kind == 0:  # 1..3 distinct bit flips in the body
            body = bytearray(bodies[i])
            for bit in rnd.sample(range(len(body) * 8), rnd.randint(1, 3)):
                body[bit >> 3] ^= 1 << (bit & 7)
            data = cobs_encode(bytes(body)) + b"\x00"
            must_reject += 1
            before = dec.frames_rejected
            out = dec.feed(data)
            rejected_ok += (not out) and dec.frames_rejected == before + 1
        elif kind == 1:  # truncated frame
            f = frames[i]
            data = f[: rnd.randrange(1, len(f) - 1)] + b"\x00"
            must_reject += 1
            out = dec.feed(data)
            rejected_ok += not out
        elif kind == 2:  # random byte substitutions / insertions / deletions
            f = bytearray(frames[i][:-1])
            for _ in range(rnd.randint(1, 3)):
                op, pos = rnd.randrange(3), rnd.randrange(len(f))
                if op == 0:
                    f[pos] = rnd.randrange(256)
                elif op == 1:
                    f.insert(pos, rnd.randrange(256))
                elif len(f) > 1:
                    del f[pos]
            data = bytes(f) + b"\x00"
            out = dec.feed(data)
        elif kind == 3:  # pure garbage
            data = rnd.randbytes(rnd.randrange(1, 150)) + b"\x00"
            out = dec.feed(data)
        else:  # valid frame, possibly preceded by delimiter-terminated garbage
            garbage = rnd.randbytes(rnd.randrange(0, 20)).replace(b"\x00", b"") + b"\x00"
            data = garbage + frames[i]
            out = dec.feed(data)
            valid += 1
            valid_ok += bool(out) and out[-1] == pool[i]
        _check_accepted(out, data)
    assert rejected_ok == must_reject > 30_000
    assert valid_ok == valid > 20_000
    assert dec.frames_rejected >= must_reject


def test_fuzz_n100_parser() -> None:
    rng = np.random.default_rng(7)
    rnd = random.Random(7)
    pool_n = 500
    payloads = rng.integers(0, 256, size=(pool_n, 56), dtype=np.uint8)
    # float32 sign/exponent bytes of 0x7F/0xFF may encode NaN, whose payload bits a
    # Python float does not preserve; keep them out so that re-encoding is exact.
    top = payloads[:, 3:48:4]
    top[(top & 0x7F) == 0x7F] &= 0xBF
    payloads[rng.random(pool_n) < 0.5, 5] = 0xFC  # headers hidden inside payloads
    frames = []
    for k in range(pool_n):
        ftype, ln = (0x40, 56) if k % 2 else (0x41, 48)
        frames.append(n100.build_frame(ftype, payloads[k, :ln].tobytes(), seq=k & 0xFF))
    expected = [n100.N100Parser().feed(f)[0] for f in frames]
    flush = bytes(n100.MAX_FRAME)  # completes any false candidate still buffered
    must_reject = wrongly = valid = valid_ok = 0
    for _ in range(N_CASES):
        i = rnd.randrange(pool_n)
        f = frames[i]
        parser = n100.N100Parser()
        kind = rnd.randrange(5)
        if kind == 0:  # 1..3 payload bit flips: CRC-16/XMODEM must catch them
            b = bytearray(f)
            for bit in rnd.sample(range((len(f) - 8) * 8), rnd.randint(1, 3)):
                b[7 + (bit >> 3)] ^= 1 << (bit & 7)
            must_reject += 1
            out = parser.feed(bytes(b))
            wrongly += len(out)
        elif kind == 1:  # corrupt a header/CRC/end byte, then a valid frame
            b = bytearray(f)
            pos = rnd.choice((0, 1, 2, 3, 4, 5, 6, len(b) - 1))
            b[pos] ^= rnd.randrange(1, 256)
            must_reject += 1
            wrongly += len(parser.feed(bytes(b)))
            j = rnd.randrange(pool_n)
            out = parser.feed(frames[j]) + parser.feed(flush)
            valid += 1
            valid_ok += expected[j] in out
            for fr in out:
                assert n100.encode_n100(fr) in bytes(b) + frames[j]
        elif kind == 2:  # truncated frame followed by a valid one
            j = rnd.randrange(pool_n)
            data = f[: rnd.randrange(1, len(f) - 1)] + frames[j]
            out = parser.feed(data) + parser.feed(flush)
            valid += 1
            valid_ok += expected[j] in out
            for fr in out:
                assert n100.encode_n100(fr) in data
        elif kind == 3:  # garbage rich in header bytes
            g = rng.integers(0, 256, size=rnd.randrange(1, 200), dtype=np.uint8)
            g[rng.random(g.size) < 0.1] = 0xFC
            data = g.tobytes()
            for fr in parser.feed(data):
                assert n100.encode_n100(fr) in data
        else:  # valid frame in odd chunks
            cut = rnd.randrange(1, len(f))
            out = parser.feed(f[:cut]) + parser.feed(f[cut:])
            valid += 1
            valid_ok += out == [expected[i]]
    assert wrongly == 0
    assert must_reject > 30_000
    assert valid_ok == valid > 50_000
