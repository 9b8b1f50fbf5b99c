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


def pack(vec: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int) -> bytes:
    """vec (c,) float -> bytes; lo, hi (>= c,) per-dimension range (prefix used)."""
    c = len(vec)
    if bits == 32:
        return np.asarray(vec, "<f4").tobytes()
    if bits == 16:
        return np.asarray(vec, "<f2").tobytes()
    levels = (1 << bits) - 1
    span = np.maximum(hi[:c] - lo[:c], 1e-12)
    q = np.clip(np.round((vec - lo[:c]) / span * levels), 0, levels).astype(np.uint8)
    bitsarr = np.unpackbits(q[:, None], axis=1)[:, 8 - bits:]
    return np.packbits(bitsarr.reshape(-1)).tobytes()


def unpack(data: bytes, c: int, lo: np.ndarray, hi: np.ndarray, bits: int) -> np.ndarray:
    if len(data) != vector_bytes(c, bits):
        raise CodecError(f"vector of {len(data)} bytes, expected {vector_bytes(c, bits)} for {c} dims at {bits} bits")
    if bits == 32:
        return np.frombuffer(data, "<f4").astype(np.float32)
    if bits == 16:
        return np.frombuffer(data, "<f2").astype(np.float32)
    levels = (1 << bits) - 1
    b = np.unpackbits(np.frombuffer(data, np.uint8))[: c * bits].reshape(c, bits)
    q = np.packbits(np.concatenate([np.zeros((c, 8 - bits), np.uint8), b], axis=1), axis=1)[:, 0].astype(np.float64)
    return (lo[:c] + q / levels * (hi[:c] - lo[:c])).astype(np.float32)
