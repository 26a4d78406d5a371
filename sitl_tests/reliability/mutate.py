"""Seeded byte-level mutation fuzzing (deterministic for a seed): random bytes, bit flips,
byte replacement, insertion, deletion, truncation, duplication and splicing of valid frames.

Hypothesis drives the same parsers in the pytest suite (shrinking, edge cases); this engine
gives the report its volume at a known cost (hundreds of thousands of inputs per minute).
"""

from __future__ import annotations

import random
from collections.abc import Sequence

HOSTILE_FLOATS: tuple[float, ...] = (
    float("nan"), float("inf"), float("-inf"), 3.4028234663852886e38, -3.4028234663852886e38,
    1e30, -1e30, 1e-45, -0.0, 0.0, 1.0, -1.0, 2.0, 3.0, 0.5, 90.0, 90.00001, 89.99999, 180.0,
    -180.0, 360.0, 30.0, 30.00001, 50.0, 50.00001, 222.0, 222.00001, 1e6, -1e6, 65535.0,
    4294967296.0,
)


def random_bytes(rng: random.Random, max_len: int = 300) -> bytes:
    return rng.randbytes(rng.randint(1, max_len))


def mutate(rng: random.Random, data: bytes, corpus: Sequence[bytes] = (),
           max_ops: int = 4) -> bytes:
    """1..max_ops random edits of ``data`` (never returns an empty input)."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, max_ops)):
        op = rng.randrange(8)
        if not buf:
            buf = bytearray(rng.randbytes(rng.randint(1, 32)))
            continue
        i = rng.randrange(len(buf))
        if op == 0:  # bit flip
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1:  # byte replace
            buf[i] = rng.randrange(256)
        elif op == 2:  # insert random bytes
            buf[i:i] = rng.randbytes(rng.randint(1, 8))
        elif op == 3:  # delete a run
            del buf[i:i + rng.randint(1, 8)]
        elif op == 4:  # truncate
            del buf[max(1, i):]
        elif op == 5:  # duplicate a chunk
            j = min(len(buf), i + rng.randint(1, 16))
            buf[j:j] = buf[i:j]
        elif op == 6 and corpus:  # splice with another valid frame
            other = rng.choice(corpus)
            k = rng.randrange(len(other) + 1)
            buf = buf[:i] + bytearray(other[k:])
        else:  # interesting byte values
            buf[i] = rng.choice((0x00, 0xFF, 0x7F, 0x80, 0xFD, 0xFE, 0xAA, 0x7E, 0x7D))
    if not buf:
        buf = bytearray(b"\x00")
    return bytes(buf)


def hostile_float(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.6:
        return rng.choice(HOSTILE_FLOATS)
    if r < 0.8:
        return rng.uniform(-200.0, 200.0)
    return rng.uniform(-1e6, 1e6)
