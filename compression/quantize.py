"""Scalar quantization of vector parts with per-dimension ranges fixed at fit time (stored once in the
container header, so each object costs exactly ceil(c * bits / 8) bytes)."""

from __future__ import annotations

import numpy as np

from ssrloc.core.errors import CodecError, UsageError

BITS = (32, 16, 8, 6, 4)


def check_bits(bits: int) -> int:
    if bits not in BITS:
        raise UsageError(f"{bits} not supported; choose one of {', '.join(map(str, BITS))}", param="bits")
    return bits


def vector_bytes(dims: int, bits: int) -> int:
    return (dims * bits + 7) // 8


def to_levels(vecs: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int) -> np.ndarray:
    """(N, c) floats -> (N, c) integer levels in [0, 2^bits) on the per-dimension ranges lo, hi (prefix used)."""
    c = vecs.shape[-1]
    levels = (1 << bits) - 1
    span = np.maximum(hi[:c] - lo[:c], 1e-12)
    return np.clip(np.round((vecs - lo[:c]) / span * levels), 0, levels).astype(np.int64)


def from_levels(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int) -> np.ndarray:
    """The inverse of `to_levels` (the centre of each level): (..., c) int -> float32."""
    c = q.shape[-1]
    levels = (1 << bits) - 1
    return (lo[:c] + q.astype(np.float64) / levels * (hi[:c] - lo[:c])).astype(np.float32)


def pack(vec: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int) -> bytes:
    """vec (c,) float -> bytes; lo, hi (>= c,) per-dimension range (prefix used)."""
    if bits == 32:
        return np.asarray(vec, "<f4").tobytes()
    if bits == 16:
        return np.asarray(vec, "<f2").tobytes()
    return pack_levels(to_levels(np.asarray(vec)[None, :], lo, hi, bits)[0], bits)


def pack_levels(q: np.ndarray, bits: int) -> bytes:
    """(c,) integer levels (bits < 16) -> the fixed-length code, ceil(c * bits / 8) bytes."""
    bitsarr = np.unpackbits(np.asarray(q, np.uint8)[:, None], axis=1)[:, 8 - bits:]
    return np.packbits(bitsarr.reshape(-1)).tobytes()


def unpack(data: bytes, c: int, lo: np.ndarray, hi: np.ndarray, bits: int) -> np.ndarray:
    if len(data) != vector_bytes(c, bits):
        raise CodecError(f"vector of {len(data)} bytes, expected {vector_bytes(c, bits)} for {c} dims at {bits} bits")
    if bits == 32:
        return np.frombuffer(data, "<f4").astype(np.float32)
    if bits == 16:
        return np.frombuffer(data, "<f2").astype(np.float32)
    return from_levels(unpack_levels(data, c, bits), lo, hi, bits)


def unpack_levels(data: bytes, c: int, bits: int) -> np.ndarray:
    """A fixed-length code of c levels (bits < 16) -> (c,) int64."""
    b = np.unpackbits(np.frombuffer(data, np.uint8))[: c * bits].reshape(c, bits)
    return np.packbits(np.concatenate([np.zeros((c, 8 - bits), np.uint8), b], axis=1), axis=1)[:, 0].astype(np.int64)
