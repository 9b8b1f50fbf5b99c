"""Portable LLMZip: the LLMZip stream format (llmzip.py: 1-byte checksum, arithmetic-coded tokens, 8-bit in-stream
checks after the 4th token and every 32nd, the canonical-stream check, bounded work on a corrupt stream) with its
probabilities from the exact-integer model (intlm.py) instead of the float one. Every number of the model is an
integer computed exactly, so a stream decodes bit for bit on any machine: another ISA, another float kernel
family (`ATEN_CPU_CAPABILITY`), another thread count — and in any batch. The float coder's batch-shape contract
(blocks coded in lockstep, decoded in the same batches) is gone: `encode_many` runs every caption's tokens as
one prefill, `decode_many` runs any streams in lockstep, `decode_at` decodes one stream alone.

Its identity starts with `int:` (containers store it under their own tag); a stream that fails a check under a
matching identity is corrupt, and says so.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import time
from dataclasses import dataclass

import numpy as np

from ssrloc.core.errors import CodecError, UsageError

from .arith import PRECISION as ARITH_BITS
from .arith import Decoder, Encoder
from .container import PORTABLE_PREFIX
from .intlm import IntLM, load_int_lm
from .llmzip import CHECK_LEVELS, CHECKSUM_BYTES, DEFAULT_CONTEXT, StreamFormat, _checksum, _token_check, text_tokens

LOGIT_ROWS = 256  # rows of logits (V int64 each) in memory at once


@dataclass(frozen=True)
class PortableConfig:
    context: str = DEFAULT_CONTEXT
    precision: int = 24  # log2 of the frequency total
    max_tokens: int = 1024  # per text; a decode that runs past it is corrupt
    tokens_per_byte: int = 16  # and at most 16 + this many tokens per payload byte (bounds corrupt decodes)
    first_check: int = 4
    check_every: int = 32
    rows: int = 512  # token rows per prefill call while encoding (speed and memory only: not in the identity)
    streams: int = 256  # streams decoded in lockstep (speed and memory only: not in the identity)
    threads: int | None = None  # threads while coding; None: the cores no other process is running on, per call
    # (speed only: the streams are the same at any count)


def _runnable_here() -> int:
    """This process's threads in the run queue now (a BLAS pool still spinning after its last call counts)."""
    n = 0
    for t in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{t}/stat") as f:
                n += f.read().rsplit(")", 1)[1].split()[0] == "R"
        except (OSError, IndexError):
            continue
    return n


def free_cores() -> int:
    """The cores of this process's affinity that no other process's runnable task holds right now (Linux: the
    runnable count of /proc/loadavg less this process's own runnable threads; the least of three reads 2 ms apart):
    2 on an idle 2-core machine, 1 beside one CPU-bound process; all cores where /proc cannot be read. A static
    thread split runs at the pace of its slowest thread, so a coder beside a competitor is faster on the one free
    core than on two (measured: 2 threads fall from 294 to 167 tokens/s beside one, 1 thread keeps 201;
    benchmarks/bench_llmzip.py)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    others = []
    for k in range(3):
        try:
            with open("/proc/loadavg") as f:
                running = int(f.read().split()[3].split("/")[0])
            others.append(max(0, running - _runnable_here()))
        except (OSError, ValueError, IndexError):
            return cores
        if k < 2:
            time.sleep(0.002)
    return max(1, cores - min(others))


@contextlib.contextmanager
def _coding_threads(n: int | None):
    """numba's and BLAS's thread counts for one coding call (restored after)."""
    import numba

    n = max(1, min(n if n is not None else free_cores(), numba.config.NUMBA_NUM_THREADS))
    old = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        with _blas_pools().limit(limits=n, user_api="blas"):
            yield n
    finally:
        numba.set_num_threads(old)


@functools.lru_cache(maxsize=1)
def _blas_pools():
    """threadpoolctl's view of the loaded BLAS pools, found once (a fresh lookup per call costs ~1 ms)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


class PortableLLMZip(StreamFormat):
    """`encode(text) -> bytes`, `decode(bytes) -> text`; `encode_many` / `decode_many` / `decode_at`."""

    name = "llmzip"
    kernels = None  # no float kernel family: the streams are the same under every one
    portable = True

    def __init__(self, model: IntLM | None = None, cfg: PortableConfig = PortableConfig()):
        if not 16 <= cfg.precision <= 24 or cfg.check_every < 1 or not 1 <= cfg.first_check <= cfg.check_every \
                or cfg.rows < 1 or cfg.streams < 1 or cfg.max_tokens < 1 or (cfg.threads is not None and cfg.threads < 1):
            raise UsageError(f"llmzip: impossible settings {cfg}")
        self.model = model or load_int_lm()
        self.cfg = cfg
        self.tokenizer = self.model.tokenizer
        if len(self.model.tokenizer.encode(cfg.context, add_special_tokens=False)) + cfg.max_tokens > self.model.max_positions:
            raise UsageError(f"llmzip: context + max_tokens={cfg.max_tokens} exceed the integer model's "
                             f"{self.model.max_positions} positions")
        tok = self.tokenizer
        self._context_ids = tok.encode(cfg.context, add_special_tokens=False)
        if not self._context_ids:
            bos = tok.bos_token_id
            self._context_ids = [int(bos if bos is not None else self.model.eos_id)]
        self._prefix = None
        self.lm_steps = 0  # forward calls run (a prefill or one lockstep step)

    @property
    def identity(self) -> str:
        c = self.cfg
        s = (f"llmzip-int|arith-wnc32|{self.model.identity}|{hashlib.sha256(c.context.encode()).hexdigest()}"
             f"|p{c.precision}|h{CHECKSUM_BYTES}f{c.first_check}k{c.check_every}")
        return PORTABLE_PREFIX + hashlib.sha256(s.encode()).hexdigest()[:32]

    def tokens(self, text: str) -> list[int]:
        return text_tokens(self.model.tokenizer, self.model.eos_id, self.model.name, self.cfg.max_tokens, text)

    def _context(self):
        """The shared context's keys and values (one sequence) and the cumulative frequencies after it."""
        if self._prefix is None:
            m = len(self._context_ids)
            cache = self.model.new_cache(1, m)
            h = self.model.forward(np.array(self._context_ids), np.zeros(m, np.int64), np.arange(m), cache)
            freq = self.model.frequencies(self.model.logits(h[-1:]), self.cfg.precision)[0]
            cum = np.zeros(len(freq) + 1, np.int64)
            np.cumsum(freq, out=cum[1:])
            self._prefix = (cache, cum)
        return self._prefix

    def _chunks(self, lengths: list[int]):
        """Consecutive index ranges of at most `rows` prefill rows (at least one text each)."""
        s, rows = 0, 0
        for i, n in enumerate(lengths):
            if i > s and rows + n > self.cfg.rows:
                yield s, i
                s, rows = i, 0
            rows += n
        if s < len(lengths):
            yield s, len(lengths)

    def _intervals(self, toks: list[list[int]], progress=None):
        """Per text, the [lo, hi) of each of its tokens under the model: (lo, hi) int64 arrays per text."""
        m = len(self._context_ids)
        pcache, cum0 = self._context()
        out = []
        done = 0
        for a, b in self._chunks([len(t) - 1 for t in toks]):
            part = toks[a:b]
            cache = self.model.new_cache(b - a, m + max(len(t) for t in part))
            cache.fill_prefix(pcache, m)
            ids = np.array([x for t in part for x in t[:-1]], np.int64)
            seq = np.array([j for j, t in enumerate(part) for _ in t[:-1]], np.int64)
            pos = np.array([m + p for t in part for p in range(len(t) - 1)], np.int64)
            nxt = np.array([x for t in part for x in t[1:]], np.int64)
            lo, hi = np.empty(len(ids), np.int64), np.empty(len(ids), np.int64)
            if len(ids):
                h = self.model.forward(ids, seq, pos, cache)
                self.lm_steps += 1
                for s in range(0, len(ids), LOGIT_ROWS):
                    lo[s:s + LOGIT_ROWS], hi[s:s + LOGIT_ROWS] = self.model.intervals(
                        self.model.logits(h[s:s + LOGIT_ROWS]), nxt[s:s + LOGIT_ROWS], self.cfg.precision)
            r = 0
            for t in part:
                n = len(t) - 1
                out.append((np.concatenate([[cum0[t[0]]], lo[r:r + n]]), np.concatenate([[cum0[t[0] + 1]], hi[r:r + n]])))
                r += n
            done = b
            if progress:
                progress(done, len(toks))
        return out

    def encode_many(self, texts: list[str], progress=None) -> list[bytes]:
        toks = [self.tokens(t) for t in texts]
        total = 1 << self.cfg.precision
        out = []
        with _coding_threads(self.cfg.threads):
            intervals = self._intervals(toks, progress)
        for i, (t, (lo, hi)) in enumerate(zip(toks, intervals)):
            enc = Encoder()
            for k in range(len(t)):
                enc.encode(int(lo[k]), int(hi[k]), total)
                if self._check_follows(k + 1, k + 1 == len(t)):
                    v = _token_check(t[:k + 1])
                    enc.encode(v, v + 1, CHECK_LEVELS)
            payload = enc.finish()
            if len(t) > self._token_budget(len(payload)):
                raise CodecError(f"llmzip: text {i} is {len(t)} tokens in {len(payload)} bytes, more than the "
                                 f"decoder's budget of {self.cfg.tokens_per_byte} tokens per byte")
            out.append(_checksum(texts[i]) + payload)
        return out

    def ideal_bits(self, texts: list[str]) -> np.ndarray:
        """Per text: the sum of -log2 of each token's coded probability (frequency / 2^precision)."""
        toks = [self.tokens(t) for t in texts]
        with _coding_threads(self.cfg.threads):
            intervals = self._intervals(toks)
        return np.array([float(np.sum(self.cfg.precision - np.log2((hi - lo).astype(np.float64))))
                         for lo, hi in intervals])

    def decode_many(self, streams: list[bytes], progress=None) -> list[str]:
        """The inverse of `encode_many`, `streams` streams at a time in lockstep (any grouping gives the same
        numbers); a stream that fails a check, reads past its data or runs past its token budget is a CodecError
        naming it."""
        for k, data in enumerate(streams):
            if len(data) < CHECKSUM_BYTES:
                raise CodecError(f"llmzip: stream {k} is {len(data)} bytes, shorter than its checksum")
        out: list[str] = []
        with _coding_threads(self.cfg.threads):
            for a in range(0, len(streams), self.cfg.streams):
                out += self._decode(streams[a:a + self.cfg.streams], a)
                if progress:
                    progress(len(out), len(streams))
        return out

    def decode_at(self, streams: list[bytes], index: int) -> str:
        """One caption of a map, decoded alone (its numbers do not depend on the others)."""
        if not 0 <= index < len(streams):
            raise IndexError(f"caption {index} of {len(streams)}")
        with _coding_threads(self.cfg.threads):
            return self._decode([streams[index]], index)[0]

    def _decode(self, streams: list[bytes], first: int) -> list[str]:
        m = len(self._context_ids)
        pcache, cum0 = self._context()
        total = 1 << self.cfg.precision
        n = len(streams)
        decoders = [Decoder(d[CHECKSUM_BYTES:]) for d in streams]
        shadows = [Encoder() for _ in streams]
        budget = [self._token_budget(len(d) - CHECKSUM_BYTES) for d in streams]
        toks: list[list[int]] = [[] for _ in streams]
        cache = self.model.new_cache(n, m + 32)
        cache.fill_prefix(pcache, m)
        active = list(range(n))
        logits = None
        while active:
            targets = np.array([decoders[i].target(total) for i in active], np.int64)
            if logits is None:
                syms = np.searchsorted(cum0, targets, side="right") - 1
                lo, hi = cum0[syms], cum0[syms + 1]
            else:
                syms, lo, hi = self.model.find(logits, targets, self.cfg.precision)
            still = []
            for r, i in enumerate(active):
                name = first + i
                decoders[i].consume(int(lo[r]), int(hi[r]), total)
                if decoders[i].overrun > ARITH_BITS:
                    raise CodecError(f"llmzip: stream {name} is corrupt (it decodes past the end of its data)")
                shadows[i].encode(int(lo[r]), int(hi[r]), total)
                toks[i].append(int(syms[r]))
                ended = toks[i][-1] == self.model.eos_id
                if self._check_follows(len(toks[i]), ended):
                    v = _token_check(toks[i])
                    if decoders[i].target(CHECK_LEVELS) != v:
                        raise CodecError(f"llmzip: stream {name} is corrupt (its check after {len(toks[i])} tokens "
                                         "does not match)")
                    decoders[i].consume(v, v + 1, CHECK_LEVELS)
                    shadows[i].encode(v, v + 1, CHECK_LEVELS)
                if ended:
                    self._check(toks[i], streams[i], name, shadows[i])
                elif len(toks[i]) >= budget[i]:
                    raise CodecError(f"llmzip: stream {name} decodes past its token budget (corrupt)")
                else:
                    still.append(i)
            active = still
            if active:
                ids = np.array([toks[i][-1] for i in active], np.int64)
                pos = np.array([m + len(toks[i]) - 1 for i in active], np.int64)
                logits = self.model.logits(self.model.forward(ids, np.array(active, np.int64), pos, cache))
                self.lm_steps += 1
        return [self.model.tokenizer.decode(t[:-1], clean_up_tokenization_spaces=False) for t in toks]
