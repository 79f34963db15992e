"""Byte-level and JSON-level mutations of valid inputs, driven by one ``numpy.random.Generator``.

Every function takes the generator as its first argument, so a run is reproducible from its seed.
"""
from __future__ import annotations

import json
import struct

import numpy as np

#: Bytes that parsers treat specially: MAVLink 1/2 magic, zero, sign and range edges.
INTERESTING_BYTES = (0x00, 0x01, 0x7F, 0x80, 0xFE, 0xFF, 0xFD)
#: Float values at the edges: NaN, infinities, float32 extremes, denormals, huge and tiny.
INTERESTING_FLOATS = (float("nan"), float("inf"), float("-inf"), 0.0, -0.0, 1.0, -1.0, 3.4028234663852886e38,
                      -3.4028234663852886e38, 1e38, 1e-45, 1.17549435e-38, 1e5 + 1.0, -1e5 - 1.0, 101.0, 1e300,
                      -1e300, 5e-324)
#: Integers at the edges of u8 .. u64 and their signed counterparts.
INTERESTING_INTS = (0, 1, 2, 0x7F, 0x80, 0xFF, 0x7FFF, 0x8000, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF,
                    0x7FFFFFFFFFFFFFFF, 0xFFFFFFFFFFFFFFFF)


def pick(rng: np.random.Generator, seq):
    return seq[int(rng.integers(len(seq)))]


def random_bytes(rng: np.random.Generator, n: int) -> bytes:
    return rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()


def _flip_bits(rng, b: bytearray) -> None:
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))


def _set_bytes(rng, b: bytearray) -> None:
    for _ in range(int(rng.integers(1, 5))):
        b[int(rng.integers(len(b)))] = pick(rng, INTERESTING_BYTES) if rng.random() < 0.5 else int(rng.integers(256))


def _set_word(rng, b: bytearray) -> None:
    """Overwrite an aligned 4- or 8-byte word with an interesting float or integer."""
    size = 8 if rng.random() < 0.5 else 4
    if len(b) < size:
        return
    at = int(rng.integers(0, len(b) - size + 1))
    if rng.random() < 0.6:
        v = pick(rng, INTERESTING_FLOATS)
        try:
            word = struct.pack("<d" if size == 8 else "<f", v)
        except OverflowError:  # beyond float32
            word = struct.pack("<f", float("inf") if v > 0 else float("-inf"))
    else:
        word = (pick(rng, INTERESTING_INTS) & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
    b[at:at + size] = word


def mutate_bytes(rng: np.random.Generator, data: bytes, others: list[bytes] = (), max_len: int = 4096) -> bytes:
    """One to three random byte-level mutations of ``data`` (bit flips, byte and word overwrites, truncation,
    extension, deletion, insertion, duplication, splicing with another seed, repetition)."""
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(10))
        if not b:
            b = bytearray(random_bytes(rng, int(rng.integers(1, 64))))
            continue
        if op == 0:
            _flip_bits(rng, b)
        elif op == 1:
            _set_bytes(rng, b)
        elif op == 2:
            _set_word(rng, b)
        elif op == 3:  # truncate
            del b[int(rng.integers(len(b))):]
        elif op == 4:  # extend
            b += random_bytes(rng, int(rng.integers(1, 64)))
        elif op == 5:  # delete a slice
            i = int(rng.integers(len(b)))
            del b[i:i + int(rng.integers(1, 16))]
        elif op == 6:  # insert
            i = int(rng.integers(len(b) + 1))
            b[i:i] = random_bytes(rng, int(rng.integers(1, 16)))
        elif op == 7:  # duplicate a slice
            i = int(rng.integers(len(b)))
            b[i:i] = b[i:i + int(rng.integers(1, 32))]
        elif op == 8 and others:  # splice with another seed
            o = pick(rng, others)
            b = b[:int(rng.integers(len(b) + 1))] + o[int(rng.integers(len(o) + 1)):]
        else:  # repeat
            b = b * int(rng.integers(2, 5))
    return bytes(b[:max_len])


def random_json_value(rng: np.random.Generator, depth: int = 0):
    """A random JSON-able value: scalars at the edges (NaN, huge integers, long strings) and nested containers."""
    k = int(rng.integers(11 if depth < 4 else 7))
    if k == 0:
        return None
    if k == 1:
        return bool(rng.random() < 0.5)
    if k == 2:
        return int(pick(rng, INTERESTING_INTS)) * (-1 if rng.random() < 0.3 else 1)
    if k == 3:
        return pick(rng, INTERESTING_FLOATS)
    if k == 4:
        return 10 ** int(rng.integers(20, 400))  # beyond float range
    if k == 5:
        return pick(rng, ("start", "done", "abort", "", "x" * int(rng.integers(1, 300)), "\u0000", "\ud800"))
    if k == 6:
        return float(rng.normal() * 10 ** int(rng.integers(0, 12)))
    if k in (7, 8):
        return [random_json_value(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    return {pick(rng, ("kind", "slots", "t0", "who", "reason", "x")): random_json_value(rng, depth + 1)
            for _ in range(int(rng.integers(0, 4)))}


def mutate_json(rng: np.random.Generator, data: bytes) -> bytes:
    """A structural mutation of a JSON object: replace, add or drop a key, nest deeply, or emit raw literals."""
    try:
        obj = json.loads(data)
    except ValueError:
        obj = {}
    op = int(rng.integers(6))
    if op == 0 and isinstance(obj, dict) and obj:
        key = pick(rng, sorted(obj))
        obj[key] = random_json_value(rng)
    elif op == 1 and isinstance(obj, dict):
        obj[pick(rng, ("kind", "slots", "t0", "who", "reason", "extra"))] = random_json_value(rng)
    elif op == 2 and isinstance(obj, dict) and obj:
        del obj[pick(rng, sorted(obj))]
    elif op == 3:  # deep nesting: a recursion bomb for naive decoders
        n = int(rng.integers(100, 20000))
        return (b"[" * n + b"]" * n) if rng.random() < 0.5 else b'{"kind":' * n
    elif op == 4:  # JSON's non-standard literals and oversized numbers, spliced as text
        lit = pick(rng, (b"NaN", b"Infinity", b"-Infinity", b"1e999", b"9" * 5000, b"-0", b'"\\ud800"'))
        return b'{"kind": "start", "slots": %s, "t0": %s}' % (lit, pick(rng, (lit, b"0", b"1.5")))
    else:
        obj = random_json_value(rng)
    try:
        return json.dumps(obj).encode("utf-8", "surrogatepass")
    except (ValueError, OverflowError):
        return data
