"""An exact-integer causal LM (SmolLM2 / Llama architecture) for portable LLMZip: the same next-token
frequencies, bit for bit, on every machine — any ISA, any float kernel (`ATEN_CPU_CAPABILITY`), any thread
count, any batch shape, any grouping of rows into calls.

Why the float model cannot: a float sum's value depends on the order of its additions, and every matrix
product, norm and softmax of a float forward is a sum whose order the kernel picks (SIMD width, blocking,
threads, batch shape). Integer addition is associative, so here every number of a forward is an integer
and every sum is exact:

- **weights**: each matrix row int8 (|w| <= 127) times a row scale m·2^-e (m a 13-bit integer), quantized
  once from the float model (`build_int_model`) and hashed into the identity;
- **activations**: int64 fixed point, value × 2^16 (`FRAC`), clipped to |x| < 2^31;
- **matrix products**: each input row quantized to int8 by its own absolute maximum (so a row's numbers
  never depend on the rows beside it), products of int8 × int8 summed exactly: in int32 by a numba kernel,
  or by a float32 BLAS over integer-valued floats in chunks of at most 1024 terms — every partial sum is an
  integer of magnitude <= 1024 · 127² < 2^24, so every float addition is exact and the result is the exact
  integer in any order, any blocking, any thread count (`_exact_matmul`; the suite checks both engines
  against int64 products, and `IntLM` checks its engine on every load);
- **rescaling**: a product's integers times its weight row's and input row's 13-bit scales, in float64 products
  that are all exact (integers below 2^51 times powers of two);
- **RMSNorm**: an exact int64 sum of squares and an exact integer square root (a float sqrt corrected by
  integer comparisons);
- **RoPE, softmax, SiLU**: tables, not libm: cos/sin of every position's angles (mpmath, pure-Python
  arbitrary precision, rounded to 2^-30), exp(-x) as a two-level table and sigmoid as an interpolated one
  (Python's `decimal`, correctly rounded, rounded to 2^-30); the tables are hashed into the identity;
- **the next-token distribution**: integer frequencies (each >= 1, total 2^precision) from the exp table
  and one integer division per row (`_row_freqs`).

Against the float model on the 176 map captions of rooms 0/1: +1.2 % bytes per caption; int8 weights are a
quarter of the float32 bytes each step reads (benchmarks/bench_llmzip.py, docs/portable-captions).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from decimal import Decimal, localcontext
from pathlib import Path

import numba
import numpy as np

import ssrloc.core.parallel  # noqa: F401  (numba's work-queue layer)
from ssrloc.core.errors import BackendError, CodecError

from .lm import DEFAULT_LM, _file_sha256, _tokenizer_hash, cache_root, load_lm, smollm2_path

FRAC = 16  # activations: value × 2^FRAC
ONE = 1 << FRAC
CLIP = (1 << 31) - 1  # |activation| bound (2^15 in value)
QK_CLIP = (1 << 27) - 1  # |query|, |key| bound before their dot (2^11 in value): 64 products of 2^54 fit int64
TAB = 30  # tables (cos, sin, exp): value × 2^TAB
EXP_HI_STEP = 10  # exp(-d), d in 2^-16: exp table hi part per 2^(16-10) = 1/64, lo part per 2^-16
EXP_MAX = 32  # exp(-d) = 0 for d >= 32
P_FRAC = 24  # attention probabilities × 2^24
SIG_STEP = 8  # sigmoid table: entries per 1/256
SIG_MAX = 16  # sigmoid(x) = 1 for x >= 16
BLAS_MIN_ROWS = 24  # from this many rows a product runs through float32 BLAS (exact, see above)
BLAS_CHUNK = 1024  # terms per exact float32 partial product: 1024 · 127² < 2^24
WM_BITS = 13  # weight row scales: a 13-bit mantissa (so a product's three factors stay below 2^51: see _dequant)
SCHEME = "int8w13-a8row-q16-exp2lvl30-sig256lin30-rope30-freqinv32-f64exact-v3"  # every constant above, named in the identity

_CFG_KEYS = ("hidden_size", "intermediate_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
             "head_dim", "vocab_size", "rms_norm_eps", "rope_theta")


# ---------------------------------------------------------------------------------------------- tables
def exp_tables() -> tuple[np.ndarray, np.ndarray]:
    """exp(-hi/64) and exp(-lo/2^16) × 2^30, rounded half-even by Python's decimal (correctly rounded, the
    same digits on every platform): exp(-d/2^16) = hi[d >> 10] · lo[d & 1023] / 2^30."""
    with localcontext() as ctx:
        ctx.prec = 40
        scale = Decimal(1 << TAB)
        n_hi = EXP_MAX << (FRAC - EXP_HI_STEP)
        hi = [int((Decimal(-k) / (1 << (FRAC - EXP_HI_STEP))).exp() * scale + Decimal("0.5")) for k in range(n_hi)]
        lo = [int((Decimal(-k) / (1 << FRAC)).exp() * scale + Decimal("0.5")) for k in range(1 << EXP_HI_STEP)]
    return np.array(hi, np.int64), np.array(lo, np.int64)


def sigmoid_table() -> np.ndarray:
    """sigmoid(k / 256) × 2^30 for 0 <= k <= 16 · 256 (decimal, correctly rounded exp): SiLU's sigmoid by linear
    interpolation between entries (error < 3e-7), 1 beyond 16."""
    with localcontext() as ctx:
        ctx.prec = 40
        one = Decimal(1)
        return np.array([int(one / (one + (Decimal(-k) / (1 << SIG_STEP)).exp()) * (1 << TAB) + Decimal("0.5"))
                         for k in range((SIG_MAX << SIG_STEP) + 1)], np.int64)


def rope_tables(positions: int, head_dim: int, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of p · theta^(-2i/head_dim) × 2^30 for p < positions, i < head_dim/2 (mpmath, 40 digits:
    pure-Python arbitrary precision, no libm). Computed by the angle-addition recurrence in mpmath's
    arithmetic, exact to far below the rounding."""
    import mpmath

    ctx = mpmath.mp
    with mpmath.workdps(40):
        half = head_dim // 2
        base = ctx.mpf(repr(float(theta)))  # the config's float, exactly as written
        cos = np.zeros((positions, half), np.int64)
        sin = np.zeros((positions, half), np.int64)
        for i in range(half):
            w = ctx.power(base, ctx.mpf(-2 * i) / head_dim)
            c1, s1 = ctx.cos(w), ctx.sin(w)
            c, s = ctx.mpf(1), ctx.mpf(0)
            for p in range(positions):
                cos[p, i] = int(ctx.nint(c * (1 << TAB)))
                sin[p, i] = int(ctx.nint(s * (1 << TAB)))
                c, s = c * c1 - s * s1, s * c1 + c * s1
    return cos, sin


# ---------------------------------------------------------------------------------------------- kernels
@numba.njit(cache=True, inline="always")
def _rshift(v, s):  # pragma: no cover (compiled)
    """round(v / 2^s), halves up, s >= 0 (an arithmetic shift floors)."""
    if s <= 0:
        return v << (-s)
    return (v + (np.int64(1) << (s - 1))) >> s


@numba.njit(cache=True, inline="always")
def _rdiv(a, b):  # pragma: no cover (compiled)
    """round(a / b) for b > 0, halves away from zero."""
    if a >= 0:
        return (2 * a + b) // (2 * b)
    return -((-2 * a + b) // (2 * b))


@numba.njit(cache=True, inline="always")
def _clip(v, c):  # pragma: no cover (compiled)
    return c if v > c else (-c if v < -c else v)


@numba.njit(cache=True, inline="always")
def _bitlen(v):  # pragma: no cover (compiled)
    n = 0
    while v > 0:
        v >>= 1
        n += 1
    return n


@numba.njit(cache=True, inline="always")
def _exp_neg(d, hi, lo):  # pragma: no cover (compiled)
    """exp(-d / 2^16) × 2^30 for d >= 0."""
    if d >= (EXP_MAX << FRAC):
        return np.int64(0)
    return (hi[d >> EXP_HI_STEP] * lo[d & ((1 << EXP_HI_STEP) - 1)] + (np.int64(1) << (TAB - 1))) >> TAB


@numba.njit(cache=True)
def _isqrt(n):  # pragma: no cover (compiled)
    """floor(sqrt(n)) for 0 <= n < 2^62, exact: a float guess corrected by integer comparisons."""
    r = np.int64(np.sqrt(np.float64(n)))
    while r * r > n:
        r -= 1
    while (r + 1) * (r + 1) <= n:
        r += 1
    return r


# Every row-wise kernel: a row function and a driver that runs rows in parallel, or in a plain loop when there are
# at most SERIAL_ROWS of them (a parallel launch costs ~40 µs: a one-row decode step makes ~300 of them).
SERIAL_ROWS = 2


@numba.njit(cache=True, inline="always")
def _quant_scale(am):  # pragma: no cover (compiled)
    """(shift, multiplier) with x · mul / 2^shift = 127 x / am to 24 bits, for |x| <= am < 2^31: round(127 x / am)
    is (x · mul + 2^(shift-1)) >> shift, one multiply a value instead of one division (|x · mul| < 2^56)."""
    sh = 17 + _bitlen(am)
    return sh, (np.int64(127) << sh) // am


@numba.njit(cache=True, inline="always")
def _rmsnorm_row(h, gamma, eps_q32, q, amax, r):  # pragma: no cover (compiled)
    """x = h · gamma / rms(h), quantized by its absolute maximum: u = (h >> k) · gamma is x · rms up to the row's
    scale, so q comes from u alone (u shifted below 2^31) and amax = max|u| / rms (one division per row)."""
    K = h.shape[1]
    m = np.int64(0)
    for i in range(K):
        a = abs(h[r, i])
        if a > m:
            m = a
    k = max(0, _bitlen(m) - 26)
    ss = np.int64(0)
    for i in range(K):
        v = h[r, i] >> k
        ss += v * v
    rms = _isqrt(ss // K + (eps_q32 >> (2 * k)))
    if rms < 1:
        rms = 1
    um = np.int64(0)
    for i in range(K):
        a = abs((h[r, i] >> k) * gamma[i])
        if a > um:
            um = a
    t = max(0, _bitlen(um) - 31)
    um >>= t
    if um == 0:
        um = 1
    sh, mul = _quant_scale(um)
    half = np.int64(1) << (sh - 1)
    for i in range(K):
        q[r, i] = np.int8(((((h[r, i] >> k) * gamma[i]) >> t) * mul + half) >> sh)
    amax[r] = max(1, _clip(_rdiv(um << t, rms), CLIP))


@numba.njit(parallel=True, cache=True)
def _rmsnorm_quant(h, gamma, eps_q32, q, amax):  # pragma: no cover (compiled)
    """Per row: x = h · gamma / rms(h) (2^16 fixed point; gamma × 2^16), then x quantized to int8 by its
    absolute maximum: q (R, K) int8, amax (R,) int64."""
    R = h.shape[0]
    if R <= SERIAL_ROWS:
        for r in range(R):
            _rmsnorm_row(h, gamma, eps_q32, q, amax, r)
    else:
        for r in numba.prange(R):
            _rmsnorm_row(h, gamma, eps_q32, q, amax, r)


@numba.njit(cache=True, inline="always")
def _quant_row(x, q, amax, r):  # pragma: no cover (compiled)
    K = x.shape[1]
    am = np.int64(0)
    for i in range(K):
        if abs(x[r, i]) > am:
            am = abs(x[r, i])
    if am == 0:
        am = 1
    amax[r] = am
    sh, mul = _quant_scale(am)
    half = np.int64(1) << (sh - 1)
    for i in range(K):
        q[r, i] = np.int8((x[r, i] * mul + half) >> sh)


@numba.njit(parallel=True, cache=True)
def _quant(x, q, amax):  # pragma: no cover (compiled)
    """Each row of x (2^16 fixed point) to int8 by its absolute maximum."""
    R = x.shape[0]
    if R <= SERIAL_ROWS:
        for r in range(R):
            _quant_row(x, q, amax, r)
    else:
        for r in numba.prange(R):
            _quant_row(x, q, amax, r)


@numba.njit(cache=True, inline="always")
def _dequant_row(acc, colf, amax, out, r):  # pragma: no cover (compiled)
    N = acc.shape[1]
    er = 20 - _bitlen(amax[r])
    mr = _rdiv(amax[r] << er, 127) if er >= 0 else _rdiv(amax[r] >> (-er), 127)  # 13 bits (< 8257)
    rowf = math.ldexp(np.float64(mr), -er)  # exact: an integer times a power of two
    for n in range(N):
        # acc (< 2^25) · wm (13 bits) · mr (13 bits) < 2^51, times powers of two: every product is exact in float64,
        # and so is + 0.5 (below 2^52 units of the last scale), so this is round(acc · wm · mr / 2^(we + er)) exactly
        v = np.float64(acc[r, n]) * colf[n] * rowf
        out[r, n] = _clip(np.int64(np.floor(v + 0.5)), CLIP)


@numba.njit(parallel=True, cache=True)
def _dequant(acc, colf, amax, out):  # pragma: no cover (compiled)
    """out[r, n] = round(acc[r, n] · (wm[n] 2^-we[n]) · (amax[r] / 127)) in 2^16 fixed point, the row's int8 scale as
    a 13-bit mantissa mr·2^-er and colf = wm · 2^-we (`QLinear.colf`): float64 products that are all exact (every
    factor an integer of <= 25 bits times a power of two, their product below 2^51), vectorized where a 64-bit
    integer product is not (AVX2 has none)."""
    R = acc.shape[0]
    if R <= SERIAL_ROWS:
        for r in range(R):
            _dequant_row(acc, colf, amax, out, r)
    else:
        for r in numba.prange(R):
            _dequant_row(acc, colf, amax, out, r)


@numba.njit(cache=True, inline="always")
def _dot_rows(q, w, out, n):  # pragma: no cover (compiled)
    K = w.shape[1]
    for r in range(q.shape[0]):
        acc = np.int32(0)
        for k in range(K):
            acc += np.int32(w[n, k]) * np.int32(q[r, k])
        out[r, n] = acc


@numba.njit(parallel=True, cache=True)
def _mm_i8(q, w, out):  # pragma: no cover (compiled)
    """out = q @ w.T exactly: int8 × int8 summed in int32 (|sum| <= K · 127², K <= 2^17)."""
    for n in numba.prange(w.shape[0]):
        _dot_rows(q, w, out, n)


@numba.njit(cache=True)
def _mm_i8_serial(q, w, out):  # pragma: no cover (compiled)
    """`_mm_i8` on this thread: for a row or two, one thread streaming the weights beats two woken per product
    (measured on a one-row step: 11 ms against 20 ms for the 121 products on numba's work-queue threads)."""
    for n in range(w.shape[0]):
        _dot_rows(q, w, out, n)


@numba.njit(cache=True, inline="always")
def _rope_row(x, heads, head_dim, pos, cos, sin, clip, r):  # pragma: no cover (compiled)
    half = head_dim // 2
    p = pos[r]
    for h in range(heads):
        b = h * head_dim
        for i in range(half):
            x1, x2 = _clip(x[r, b + i], clip), _clip(x[r, b + i + half], clip)
            c, s = cos[p, i], sin[p, i]
            x[r, b + i] = _clip(_rshift(x1 * c - x2 * s, TAB), clip)
            x[r, b + i + half] = _clip(_rshift(x2 * c + x1 * s, TAB), clip)


@numba.njit(parallel=True, cache=True)
def _rope(x, heads, head_dim, pos, cos, sin, clip):  # pragma: no cover (compiled)
    """Rotate (HF's rotate_half convention) the first heads × head_dim columns of x in place at each row's position."""
    R = x.shape[0]
    if R <= SERIAL_ROWS:
        for r in range(R):
            _rope_row(x, heads, head_dim, pos, cos, sin, clip, r)
    else:
        for r in numba.prange(R):
            _rope_row(x, heads, head_dim, pos, cos, sin, clip, r)


@numba.njit(cache=True, inline="always")
def _attention_row(qr, kc, vc, seq, pos, heads, kv_heads, head_dim, ehi, elo, out, r):  # pragma: no cover (compiled)
    group = heads // kv_heads
    shift = FRAC + 3  # 2^16 · sqrt(64)
    s_idx, p = seq[r], pos[r]
    sc = np.empty(p + 1, np.int64)
    acc = np.empty(head_dim, np.int64)
    for h in range(heads):
        g = h // group
        qb, kb = h * head_dim, g * head_dim
        best = np.int64(-(1 << 62))
        for j in range(p + 1):
            d = np.int64(0)
            for i in range(head_dim):
                d += np.int64(qr[r, qb + i]) * np.int64(kc[s_idx, j, kb + i])
            sc[j] = _rshift(d, shift)
            if sc[j] > best:
                best = sc[j]
        tot = np.int64(0)
        for j in range(p + 1):
            sc[j] = _exp_neg(best - sc[j], ehi, elo)
            tot += sc[j]
        inv = (np.int64(1) << (TAB + P_FRAC)) // tot  # tot >= 2^30 (the best key's own term): inv <= 2^24
        for i in range(head_dim):  # (a loop: an array expression here would be a parallel region of its own)
            acc[i] = 0
        for j in range(p + 1):
            pj = (sc[j] * inv) >> TAB  # the probability × 2^24
            for i in range(head_dim):
                acc[i] += pj * np.int64(vc[s_idx, j, kb + i])
        for i in range(head_dim):
            out[r, qb + i] = _rshift(acc[i], P_FRAC)


@numba.njit(parallel=True, cache=True)
def _attention(qr, kc, vc, seq, pos, heads, kv_heads, head_dim, ehi, elo, out):  # pragma: no cover (compiled)
    """Causal attention of each row (its sequence `seq[r]`, position `pos[r]`) over its sequence's cached keys and
    values at positions 0..pos[r]: scores q·k / sqrt(head_dim) (head_dim = 64: a shift by 3), exact int64 dot
    products; softmax by the exp table, probabilities × 2^24; the weighted sum of values exact in int64."""
    R = qr.shape[0]
    if R <= SERIAL_ROWS:
        for r in range(R):
            _attention_row(qr, kc, vc, seq, pos, heads, kv_heads, head_dim, ehi, elo, out, r)
    else:
        for r in numba.prange(R):
            _attention_row(qr, kc, vc, seq, pos, heads, kv_heads, head_dim, ehi, elo, out, r)


@numba.njit(cache=True, inline="always")
def _silu_row(gu, inter, sig, out, r):  # pragma: no cover (compiled)
    one = np.int64(1) << TAB
    top = np.int64(SIG_MAX) << FRAC
    step = FRAC - SIG_STEP
    mask = (np.int64(1) << step) - 1
    for i in range(inter):
        g = gu[r, i]
        d = abs(g)
        if d >= top:
            s = one
        else:
            k = d >> step
            s = sig[k] + (((sig[k + 1] - sig[k]) * (d & mask)) >> step)
        if g < 0:
            s = one - s
        out[r, i] = _clip(_rshift(_rshift(g * s, TAB) * gu[r, inter + i], FRAC), CLIP)


@numba.njit(parallel=True, cache=True)
def _silu_mul(gu, inter, sig, out):  # pragma: no cover (compiled)
    """out = silu(gate) · up, gate and up the two halves of gu (2^16 fixed point); sigmoid by its table."""
    R = gu.shape[0]
    if R <= SERIAL_ROWS:
        for r in range(R):
            _silu_row(gu, inter, sig, out, r)
    else:
        for r in numba.prange(R):
            _silu_row(gu, inter, sig, out, r)


@numba.njit(cache=True)
def _row_freqs(logits, r, ehi, elo, f, total):  # pragma: no cover (compiled)
    """Row r's integer frequencies into f: e_v = exp(l_v − max l) × 2^30 from the table, f_v = floor(e_v · inv / 2^32)
    + 1 with inv = floor((total − V) 2^32 / Σe) (one division a row, none a token; f_v <= e_v (total − V) / Σe + 1,
    so the sum stays within total), the remainder to the first most probable token: each >= 1, summing to total."""
    V = logits.shape[1]
    best, arg = logits[r, 0], 0
    for v in range(V):
        if logits[r, v] > best:
            best, arg = logits[r, v], v
    s = np.int64(0)
    for v in range(V):
        f[v] = _exp_neg(best - logits[r, v], ehi, elo)
        s += f[v]
    inv = ((total - V) << 32) // s  # s >= 2^30 (the best token's own term): inv < 2^26, f · inv < 2^56
    acc = np.int64(0)
    for v in range(V):
        f[v] = ((f[v] * inv) >> 32) + 1
        acc += f[v]
    f[arg] += total - acc


@numba.njit(parallel=True, cache=True)
def _frequencies(logits, precision, ehi, elo, out):  # pragma: no cover (compiled)
    """Per row: the coder's integer frequencies (`_row_freqs`), each >= 1, summing to 2^precision."""
    R, V = logits.shape
    for r in numba.prange(R):
        f = np.empty(V, np.int64)
        _row_freqs(logits, r, ehi, elo, f, np.int64(1) << precision)
        for v in range(V):
            out[r, v] = f[v]


@numba.njit(parallel=True, cache=True)
def _intervals(logits, syms, precision, ehi, elo, lo, hi):  # pragma: no cover (compiled)
    """Per row r: the interval [lo, hi) of symbol syms[r] under `_row_freqs` of row r."""
    R, V = logits.shape
    for r in numba.prange(R):
        f = np.empty(V, np.int64)
        _row_freqs(logits, r, ehi, elo, f, np.int64(1) << precision)
        below = np.int64(0)
        for v in range(syms[r]):
            below += f[v]
        lo[r], hi[r] = below, below + f[syms[r]]


@numba.njit(parallel=True, cache=True)
def _find(logits, targets, precision, ehi, elo, syms, lo, hi):  # pragma: no cover (compiled)
    """Per row r: the symbol whose `_row_freqs` interval [lo, hi) holds targets[r]."""
    R, V = logits.shape
    for r in numba.prange(R):
        f = np.empty(V, np.int64)
        _row_freqs(logits, r, ehi, elo, f, np.int64(1) << precision)
        c = np.int64(0)
        t = targets[r]
        for v in range(V):
            if t < c + f[v]:
                syms[r], lo[r], hi[r] = v, c, c + f[v]
                break
            c += f[v]


@numba.njit(parallel=True, cache=True)
def _embed(ids, w, wm, we, out):  # pragma: no cover (compiled)
    """Rows of the int8 embedding times their scale, in 2^16 fixed point."""
    R = ids.shape[0]
    K = w.shape[1]
    for r in numba.prange(R):
        t = ids[r]
        for i in range(K):
            out[r, i] = _clip(_rshift(np.int64(w[t, i]) * wm[t], we[t] - FRAC), CLIP)


# ---------------------------------------------------------------------------------------------- model
class FastTokenizer:
    """The LM's tokenizer through the `tokenizers` library alone (transformers' fast tokenizer wraps this same
    object, after ~5 s of importing transformers): `encode` without special tokens and `decode` without clean-up
    give transformers' ids and text (tests/test_llmzip.py checks it)."""

    FILE, SPECIAL = "tokenizer.json", "special_tokens.json"

    def __init__(self, backend, eos_token_id: int | None, bos_token_id: int | None):
        self.backend, self.eos_token_id, self.bos_token_id = backend, eos_token_id, bos_token_id

    @staticmethod
    def from_transformers(tok) -> "FastTokenizer":
        return FastTokenizer(tok.backend_tokenizer, tok.eos_token_id, tok.bos_token_id)

    @staticmethod
    def load(folder: Path) -> "FastTokenizer":
        import tokenizers

        special = json.loads((folder / FastTokenizer.SPECIAL).read_text())
        return FastTokenizer(tokenizers.Tokenizer.from_file(str(folder / FastTokenizer.FILE)),
                             special["eos_token_id"], special["bos_token_id"])

    def save(self, folder: Path) -> None:
        self.backend.save(str(folder / self.FILE))
        (folder / self.SPECIAL).write_text(json.dumps({"eos_token_id": self.eos_token_id,
                                                       "bos_token_id": self.bos_token_id}))

    def encode(self, text: str, add_special_tokens: bool = False) -> list[int]:
        return list(self.backend.encode(text, add_special_tokens=add_special_tokens).ids)

    def decode(self, ids, clean_up_tokenization_spaces: bool = False) -> str:
        if clean_up_tokenization_spaces:
            raise ValueError("FastTokenizer decodes without clean-up only")
        return self.backend.decode(list(ids), skip_special_tokens=False)

    def get_vocab(self) -> dict[str, int]:
        return self.backend.get_vocab(with_added_tokens=True)


@dataclass
class QLinear:
    """y = x W^T, W's row n = w[n] · wm[n] · 2^-we[n]; w int8 (N, K), wm a 13-bit integer."""

    w: np.ndarray
    wm: np.ndarray
    we: np.ndarray
    _wf: list = field(default_factory=list, repr=False)  # float32 chunks of w (exact integers), made on first use

    @functools.cached_property
    def colf(self) -> np.ndarray:
        """wm · 2^-we as float64: exact (a 13-bit integer times a power of two)."""
        return np.ldexp(self.wm.astype(np.float64), -self.we)

    @staticmethod
    def quantize(weight: np.ndarray) -> "QLinear":
        """Row-wise int8 of a float matrix: scale = max|row| / 127 as a 13-bit mantissa and an exponent, w =
        round(row / scale) clipped to ±127. Float64 element-wise (correctly rounded) and frexp (exact)."""
        wt = np.asarray(weight, np.float64)
        s = np.abs(wt).max(axis=1) / 127.0
        s[s == 0] = 1.0
        mant, ex = np.frexp(s)
        wm = np.round(mant * (1 << WM_BITS)).astype(np.int64)
        we = (WM_BITS - ex).astype(np.int64)
        scale = np.ldexp(wm.astype(np.float64), -we)
        w = np.clip(np.round(wt / scale[:, None]), -127, 127).astype(np.int8)
        return QLinear(np.ascontiguousarray(w), wm, we)

    def chunks(self) -> list[np.ndarray]:
        if not self._wf:
            k = self.w.shape[1]
            self._wf.extend(np.ascontiguousarray(self.w[:, s:s + BLAS_CHUNK].T.astype(np.float32))
                            for s in range(0, k, BLAS_CHUNK))
        return self._wf


def _exact_matmul(q: np.ndarray, lin: QLinear) -> np.ndarray:
    """(R, K) int8 @ (N, K) int8 ^T -> (R, N) exact integers: the numba int32 kernel for a few rows (on this thread
    for one or two); for more, float32
    BLAS over chunks of <= 1024 terms (every partial sum an integer below 2^24: exact in any order), the chunks
    added in float64 (exact below 2^53). int32, float32 or float64 holding the same integers."""
    r = q.shape[0]
    if r < BLAS_MIN_ROWS:
        out = np.empty((r, lin.w.shape[0]), np.int32)
        (_mm_i8_serial if r <= SERIAL_ROWS else _mm_i8)(q, lin.w, out)
        return out
    qf = q.astype(np.float32)
    chunks = lin.chunks()
    if len(chunks) == 1:
        return qf @ chunks[0]
    acc = np.zeros((r, lin.w.shape[0]), np.float64)
    for c, wf in enumerate(chunks):
        acc += qf[:, c * BLAS_CHUNK:(c + 1) * BLAS_CHUNK] @ wf
    return acc


class KVCache:
    """Per layer, keys (after RoPE) and values of every position of `n` sequences, int32 in 2^16 fixed point."""

    def __init__(self, layers: int, n: int, width: int, capacity: int = 64):
        self.k = [np.zeros((n, capacity, width), np.int32) for _ in range(layers)]
        self.v = [np.zeros((n, capacity, width), np.int32) for _ in range(layers)]

    @property
    def capacity(self) -> int:
        return self.k[0].shape[1]

    def reserve(self, positions: int) -> None:
        if positions <= self.capacity:
            return
        cap = max(positions, 2 * self.capacity)
        for arrs in (self.k, self.v):
            for i, a in enumerate(arrs):
                b = np.zeros((a.shape[0], cap, a.shape[2]), np.int32)
                b[:, :a.shape[1]] = a
                arrs[i] = b

    def fill_prefix(self, other: "KVCache", length: int) -> None:
        """Every sequence starts with `other`'s sequence 0 (a shared context) at positions < length."""
        self.reserve(length)
        for mine, theirs in ((self.k, other.k), (self.v, other.v)):
            for a, b in zip(mine, theirs):
                a[:, :length] = b[0, :length]

    def select(self, rows: np.ndarray) -> None:
        for arrs in (self.k, self.v):
            for i, a in enumerate(arrs):
                arrs[i] = np.ascontiguousarray(a[rows])


@dataclass
class IntLM:
    """The exact-integer model. `forward` advances any rows of any sequences of a cache; `frequencies` turns
    its logits into the coder's integer frequencies."""

    name: str
    cfg: dict
    tokenizer: object
    embed: QLinear  # tied: the input embedding and the output head
    layers: list  # per layer: dict of QLinear 'qkv', 'o', 'gate_up', 'down' and gamma arrays 'ln1', 'ln2'
    norm: np.ndarray  # final RMSNorm gamma × 2^16
    cos: np.ndarray
    sin: np.ndarray
    exp_hi: np.ndarray
    exp_lo: np.ndarray
    sig: np.ndarray
    source: str  # what it was quantized from (the float LM's fingerprint)
    identity: str = ""

    def __post_init__(self):
        c = self.cfg
        self.heads, self.kv_heads, self.head_dim = c["num_attention_heads"], c["num_key_value_heads"], c["head_dim"]
        self.hidden, self.inter = c["hidden_size"], c["intermediate_size"]
        self.eps_q32 = int(round(float(c["rms_norm_eps"]) * 2 ** 32))
        if self.head_dim != 64:
            raise BackendError(f"{self.name}: the integer model takes head_dim 64 (a 3-bit score shift), not "
                               f"{self.head_dim}", param="lm")
        if not self.identity:
            self.identity = self._identity()

    @property
    def eos_id(self) -> int:
        eos = self.tokenizer.eos_token_id
        return int(eos if eos is not None else 0)

    @property
    def vocab_size(self) -> int:
        return int(self.embed.w.shape[0])

    @property
    def max_positions(self) -> int:
        return int(self.cos.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"embed.w": self.embed.w, "embed.wm": self.embed.wm, "embed.we": self.embed.we, "norm": self.norm,
               "cos": self.cos, "sin": self.sin, "exp_hi": self.exp_hi, "exp_lo": self.exp_lo,
               "sig": self.sig}
        for i, layer in enumerate(self.layers):
            for k, v in layer.items():
                if isinstance(v, QLinear):
                    out[f"l{i}.{k}.w"], out[f"l{i}.{k}.wm"], out[f"l{i}.{k}.we"] = v.w, v.wm, v.we
                else:
                    out[f"l{i}.{k}"] = v
        return out

    def _identity(self) -> str:
        h = hashlib.sha256(SCHEME.encode())
        h.update(json.dumps({k: self.cfg[k] for k in _CFG_KEYS}, sort_keys=True).encode())
        h.update(_tokenizer_hash(self.tokenizer).encode())
        for k, v in sorted(self.arrays().items()):
            h.update(k.encode()); h.update(str(v.dtype).encode()); h.update(np.ascontiguousarray(v).tobytes())
        return h.hexdigest()

    def new_cache(self, n: int, capacity: int = 64) -> KVCache:
        return KVCache(len(self.layers), n, self.kv_heads * self.head_dim, capacity)

    def _linear(self, q: np.ndarray, amax: np.ndarray, lin: QLinear) -> np.ndarray:
        acc = _exact_matmul(q, lin)
        out = np.empty(acc.shape, np.int64)
        _dequant(acc, lin.colf, amax, out)
        return out

    def forward(self, ids: np.ndarray, seq: np.ndarray, pos: np.ndarray, cache: KVCache) -> np.ndarray:
        """Feed token ids[r] at position pos[r] of sequence seq[r] (rows of one sequence in increasing position;
        every earlier position of it already in the cache or in this call): (R, hidden) int64 final hidden
        states (before the final norm; `logits` takes them)."""
        ids = np.ascontiguousarray(ids, np.int64)
        seq = np.ascontiguousarray(seq, np.int64)
        pos = np.ascontiguousarray(pos, np.int64)
        if len(ids) and int(pos.max()) >= self.max_positions:
            raise CodecError(f"{self.name}: position {int(pos.max())} is past the model's {self.max_positions}")
        cache.reserve(int(pos.max()) + 1 if len(pos) else 0)
        R, H = len(ids), self.hidden
        hd, qw, kw = self.head_dim, self.heads * self.head_dim, self.kv_heads * self.head_dim
        h = np.empty((R, H), np.int64)
        _embed(ids, self.embed.w, self.embed.wm, self.embed.we, h)
        q8 = np.empty((R, H), np.int8)
        q8i = np.empty((R, self.inter), np.int8)
        amax = np.empty(R, np.int64)
        att = np.empty((R, qw), np.int64)
        mid = np.empty((R, self.inter), np.int64)
        for li, layer in enumerate(self.layers):
            _rmsnorm_quant(h, layer["ln1"], self.eps_q32, q8, amax)
            qkv = self._linear(q8, amax, layer["qkv"])
            qpart = np.ascontiguousarray(qkv[:, :qw])
            kpart = np.ascontiguousarray(qkv[:, qw:qw + kw])
            _rope(qpart, self.heads, hd, pos, self.cos, self.sin, QK_CLIP)
            _rope(kpart, self.kv_heads, hd, pos, self.cos, self.sin, QK_CLIP)
            cache.k[li][seq, pos] = kpart
            cache.v[li][seq, pos] = qkv[:, qw + kw:]
            _attention(qpart.astype(np.int32), cache.k[li], cache.v[li], seq, pos, self.heads, self.kv_heads, hd, self.exp_hi,
                       self.exp_lo, att)
            _quant(att, q8, amax)
            h += self._linear(q8, amax, layer["o"])
            np.clip(h, -CLIP, CLIP, out=h)
            _rmsnorm_quant(h, layer["ln2"], self.eps_q32, q8, amax)
            gu = self._linear(q8, amax, layer["gate_up"])
            _silu_mul(gu, self.inter, self.sig, mid)
            _quant(mid, q8i, amax)
            h += self._linear(q8i, amax, layer["down"])
            np.clip(h, -CLIP, CLIP, out=h)
        return h

    def logits(self, h: np.ndarray) -> np.ndarray:
        """(R, V) int64 next-token logits (2^16 fixed point) of final hidden states (`forward`'s rows)."""
        h = np.ascontiguousarray(h, np.int64)
        q = np.empty(h.shape, np.int8)
        amax = np.empty(len(h), np.int64)
        _rmsnorm_quant(h, self.norm, self.eps_q32, q, amax)
        return self._linear(q, amax, self.embed)

    def frequencies(self, logits: np.ndarray, precision: int) -> np.ndarray:
        """(R, V) integer frequencies of the coder (each >= 1, rows summing to 2^precision)."""
        out = np.empty(logits.shape, np.int64)
        _frequencies(np.ascontiguousarray(logits, np.int64), precision, self.exp_hi, self.exp_lo, out)
        return out

    def intervals(self, logits: np.ndarray, syms: np.ndarray, precision: int) -> tuple[np.ndarray, np.ndarray]:
        """Each row's [lo, hi) of its symbol under `frequencies` (without materialising them)."""
        n = len(logits)
        lo, hi = np.empty(n, np.int64), np.empty(n, np.int64)
        _intervals(np.ascontiguousarray(logits, np.int64), np.ascontiguousarray(syms, np.int64), precision,
                   self.exp_hi, self.exp_lo, lo, hi)
        return lo, hi

    def find(self, logits: np.ndarray, targets: np.ndarray, precision: int):
        """Each row's symbol whose [lo, hi) under `frequencies` holds its target count: (syms, lo, hi)."""
        n = len(logits)
        syms, lo, hi = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
        _find(np.ascontiguousarray(logits, np.int64), np.ascontiguousarray(targets, np.int64), precision,
              self.exp_hi, self.exp_lo, syms, lo, hi)
        return syms, lo, hi

    def self_check(self) -> None:
        """This machine's matrix-product engines give the exact integer products (a probe at the int8 extremes and
        a random one, both engines): anything else is named here, before a token is coded."""
        rng = np.random.default_rng(0)
        k = BLAS_CHUNK + 512
        w = rng.integers(-127, 128, (40, k)).astype(np.int8)
        w[0] = 127; w[1] = -127
        lin = QLinear(w, np.ones(40, np.int64), np.zeros(40, np.int64))
        for rows in (3, BLAS_MIN_ROWS + 5):
            q = rng.integers(-127, 128, (rows, k)).astype(np.int8)
            q[0] = 127; q[1] = -127
            ref = q.astype(np.int64) @ w.astype(np.int64).T
            if not np.array_equal(_exact_matmul(q, lin).astype(np.int64), ref):
                raise BackendError(f"{self.name}: this machine's {'BLAS' if rows >= BLAS_MIN_ROWS else 'int8 kernel'} "
                                   "does not give exact integer products (a float32 BLAS in reduced precision?); "
                                   "the portable coder cannot run here", param="lm")


# ---------------------------------------------------------------------------------------------- build / cache
def _gamma(weight) -> np.ndarray:
    return np.round(np.asarray(weight, np.float64) * ONE).astype(np.int64)


def build_int_model(lm, positions: int = 1088) -> IntLM:
    """Quantize a float `CausalLM` (Llama architecture) into the integer model."""
    import torch

    cfg = lm.model.config
    c = {k: getattr(cfg, k, None) for k in _CFG_KEYS}
    if c["head_dim"] is None:
        c["head_dim"] = cfg.hidden_size // cfg.num_attention_heads
    rope = getattr(cfg, "rope_parameters", None) or {}
    c["rope_theta"] = float(rope.get("rope_theta", getattr(cfg, "rope_theta", 10000.0)))
    if getattr(cfg, "model_type", None) != "llama" or rope.get("rope_type", "default") != "default" \
            or getattr(cfg, "hidden_act", "silu") != "silu" or not getattr(cfg, "tie_word_embeddings", False):
        raise BackendError(f"{lm.name}: the integer model takes a tied Llama-architecture LM with default RoPE "
                           "and SiLU", param="lm")
    sd = {k: v.detach().to(torch.float64).numpy() for k, v in lm.model.state_dict().items()}
    layers = []
    for i in range(c["num_hidden_layers"]):
        p = f"model.layers.{i}."
        layers.append({
            "qkv": QLinear.quantize(np.concatenate([sd[p + f"self_attn.{n}_proj.weight"] for n in "qkv"])),
            "o": QLinear.quantize(sd[p + "self_attn.o_proj.weight"]),
            "gate_up": QLinear.quantize(np.concatenate([sd[p + "mlp.gate_proj.weight"], sd[p + "mlp.up_proj.weight"]])),
            "down": QLinear.quantize(sd[p + "mlp.down_proj.weight"]),
            "ln1": _gamma(sd[p + "input_layernorm.weight"]), "ln2": _gamma(sd[p + "post_attention_layernorm.weight"]),
        })
    cos, sin = rope_tables(positions, c["head_dim"], c["rope_theta"])
    ehi, elo = exp_tables()
    return IntLM(lm.name, c, FastTokenizer.from_transformers(lm.tokenizer), QLinear.quantize(sd["model.embed_tokens.weight"]), layers,
                 _gamma(sd["model.norm.weight"]), cos, sin, ehi, elo, sigmoid_table(), lm.fingerprint)


def _from_arrays(name: str, cfg: dict, tok, arrays, source: str, identity: str) -> IntLM:
    def lin(p):
        return QLinear(np.ascontiguousarray(arrays[p + ".w"]), arrays[p + ".wm"], arrays[p + ".we"])
    layers = [{"qkv": lin(f"l{i}.qkv"), "o": lin(f"l{i}.o"), "gate_up": lin(f"l{i}.gate_up"), "down": lin(f"l{i}.down"),
               "ln1": arrays[f"l{i}.ln1"], "ln2": arrays[f"l{i}.ln2"]} for i in range(cfg["num_hidden_layers"])]
    return IntLM(name, cfg, tok, lin("embed"), layers, arrays["norm"], arrays["cos"], arrays["sin"],
                 arrays["exp_hi"], arrays["exp_lo"], arrays["sig"], source, identity)


def _cache_folder(source_key: str) -> Path:
    return cache_root() / "lm" / f"int-{hashlib.sha256(f'{SCHEME}|{source_key}'.encode()).hexdigest()[:24]}"


@functools.lru_cache(maxsize=2)
def load_int_lm(name: str = "smollm2") -> IntLM:
    """The integer model of a float LM, quantized once per machine and cached (`$SSRLOC_CACHE/lm/int-…`: the
    integer arrays, the tokenizer and a manifest; re-hashed on load and rebuilt if they differ)."""
    key = f"{name}|{_file_sha256(smollm2_path())}" if name == DEFAULT_LM else None
    folder = _cache_folder(key) if key else None
    if folder is not None and folder.is_dir():
        model = _load_folder(folder, name)
        if model is not None:
            model.self_check()
            return model
    model = build_int_model(load_lm(name))
    if folder is not None:
        _write_folder(folder, model)
    model.self_check()
    return model


def _load_folder(folder: Path, name: str) -> IntLM | None:
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
        with np.load(folder / "arrays.npz") as z:
            arrays = {k: z[k] for k in z.files}
        tok = FastTokenizer.load(folder)
        model = _from_arrays(name, manifest["cfg"], tok, arrays, manifest["source"], "")
    except Exception:  # a torn or foreign cache (tokenizers raises its own exception type) is rebuilt
        return None
    return model if model.identity == manifest.get("identity") else None


def _write_folder(folder: Path, model: IntLM) -> None:
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=".tmp-"))
    except OSError:
        return
    try:
        np.savez(tmp / "arrays.npz", **model.arrays())
        model.tokenizer.save(tmp)
        (tmp / "manifest.json").write_text(json.dumps({"cfg": model.cfg, "source": model.source,
                                                       "identity": model.identity, "scheme": SCHEME}))
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    except (OSError, ValueError, TypeError):
        pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
