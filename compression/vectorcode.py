"""How a quantized vector is stored: the fixed-length code (`bits` per coefficient, packed; quantize.py) or an
arithmetic code (arith.py) under a per-dimension prior fitted with the codec.

The prior of dimension d on the L = 2^bits quantization levels is a two-sided geometric distribution around
its mode m_d with decay ρ_d = a_d / 2^16 per level, as an integer table computed the same way on every machine:

    f(m_d) = 2^16,   f(q ± 1) = max(1, ⌊f(q) · a_d / 2^16⌋) moving away from the mode,   total = Σ_q f(q) ≤ 2^24

(m_d, a_d) are fitted on the codec's training vectors (the median of their levels; the decay of least code
length on a fixed grid) and stored with its parameters (`q.mode{c}`, `q.decay{c}`). Decoding gives the very levels the
fixed-length code stores: only the bytes change. A code is terminated at a byte; a decoder that reads more than
32 bits past the end of its data, or whose levels do not encode back to the very bytes it read (the code is
canonical: one byte string per vector), has been given a corrupt vector. A vector whose arithmetic code would be no
shorter than its fixed-length code is stored fixed-length: its length (exactly ceil(c · bits / 8)) says which.
"""

from __future__ import annotations

import functools

import numpy as np

from ssrloc.core.errors import CodecError

from .arith import PRECISION, Decoder, Encoder

FIXED, ARITH = "fixed", "arith"
VECTOR_CODES = (FIXED, ARITH)
DEFAULT_CODE = ARITH  # never longer than FIXED (see the module docstring)
ENTROPY_BITS = (4, 6, 8)  # levels worth a prior (16/32-bit floats are stored as they are)
_HEAD = 1 << 16
DECAY_GRID = tuple(int(round(_HEAD * r)) for r in 1 - np.geomspace(0.002, 0.75, 64))


def entropy_coded(code: str, bits: int) -> bool:
    return code == ARITH and bits in ENTROPY_BITS


@functools.lru_cache(maxsize=4096)
def _table(levels: int, mode: int, decay: int) -> np.ndarray:
    """Cumulative integer frequencies (levels + 1,) of the prior (module docstring), cum[0] = 0."""
    f = np.ones(levels, np.int64)
    v = _HEAD
    for k in range(levels):
        lo, hi = mode - k, mode + k
        if 0 <= lo < levels:
            f[lo] = max(1, v)
        if 0 <= hi < levels:
            f[hi] = max(1, v)
        v = (v * decay) >> 16
    cum = np.zeros(levels + 1, np.int64)
    np.cumsum(f, out=cum[1:])
    cum.flags.writeable = False
    return cum


def code_length_bits(hist: np.ndarray, mode: int, decay: int) -> float:
    """Bits the prior (mode, decay) spends on symbols with histogram hist (L,)."""
    cum = _table(len(hist), mode, decay)
    f = np.diff(cum)
    return float(-(hist * np.log2(f / cum[-1])).sum())


def fit_prior(hist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per dimension: (mode, decay) of least code length for histograms hist (c, L) of quantization levels."""
    c, L = hist.shape
    modes, decays = np.zeros(c, np.int64), np.zeros(c, np.int64)
    for d in range(c):
        cdf = np.cumsum(hist[d])
        m = int(np.searchsorted(cdf, cdf[-1] / 2.0)) if cdf[-1] else L // 2  # the median level
        costs = [code_length_bits(hist[d], m, a) for a in DECAY_GRID]
        modes[d], decays[d] = m, DECAY_GRID[int(np.argmin(costs))]
    return modes, decays


def level_histogram(levels: np.ndarray, bits: int) -> np.ndarray:
    """(N, c) integer levels -> (c, 2^bits) counts per dimension."""
    L = 1 << bits
    return np.stack([np.bincount(levels[:, d], minlength=L)[:L] for d in range(levels.shape[1])]).astype(np.int64) \
        if levels.size else np.zeros((levels.shape[1], L), np.int64)


def arith_encode(levels: np.ndarray, modes: np.ndarray, decays: np.ndarray, bits: int) -> bytes:
    """One vector's levels (c,) under the first c dimensions' priors -> bytes."""
    L = 1 << bits
    enc = Encoder()
    for d, q in enumerate(np.asarray(levels, np.int64)):
        cum = _table(L, int(modes[d]), int(decays[d]))
        enc.encode(int(cum[q]), int(cum[q + 1]), int(cum[-1]))
    return enc.finish()


def arith_decode(data: bytes, c: int, modes: np.ndarray, decays: np.ndarray, bits: int) -> np.ndarray:
    """bytes -> the vector's c levels (c,) int64; CodecError when the data cannot be a code of c levels."""
    L = 1 << bits
    dec = Decoder(data)
    out = np.zeros(c, np.int64)
    for d in range(c):
        out[d] = dec.decode(_table(L, int(modes[d]), int(decays[d])))
        if dec.overrun > PRECISION:
            raise CodecError(f"vector of {len(data)} bytes does not hold {c} entropy-coded coefficients (corrupt)")
    if (dec.pos + 7) // 8 < len(data) - 5:  # a code is within a few bytes of what it read
        raise CodecError(f"vector of {len(data)} bytes holds only {c} coefficients' worth of code (corrupt)")
    if arith_encode(out, modes, decays, bits) != bytes(data):
        # the encoder is deterministic, so a genuine code is the code of what it decodes to: bytes that are not
        # (a truncated or forged vector) are refused, at no cost in size
        raise CodecError(f"vector of {len(data)} bytes is not the code of the {c} levels it decodes to (corrupt)")
    return out
