"""LLMZip (Valmeekam et al. 2023): lossless text coding with a causal LM's next-token distribution
driving an arithmetic coder (`arith.py`: exact, byte-terminated).

This module is the float coder (`llmzip-float`): its streams decode only under the float kernels that coded them.
New containers take the portable coder (portable.py: the same stream format on an exact-integer model).

Determinism is the whole game. Logits differ between a full forward pass and a cached incremental one
(|Δ| ~ 4e-5) and between torch thread counts, so:
- one step function (`_LockstepLM.step`) computes every position's distribution, for encoder and decoder
  alike: the same batch shape (a block of captions formed identically from their order), the same
  incremental KV-cached calls, a fixed torch thread count set for the duration of coding;
- probabilities are quantized to integer frequencies (every token >= 1 count, total 2^PRECISION);
- every stream carries 16 bits of checks of its text (below); a decode that does not reproduce them raises
  `CodecError`. Wrong text is never returned.

Stream layout: 1 byte checksum (the low 8 bits of CRC32 of the UTF-8 text), then the arithmetic coder's bytes
(`arith.py`; the decoder reads zeros past the end). The end of text is coded as the LM's end-of-sequence token:
no length field. In-stream checks, each an 8-bit check of the tokens so far (the low byte of their CRC32) coded
as a uniform symbol (exactly 8 bits): one after the text's `first_check`-th token (4), or after its
end-of-sequence token if the text is shorter, and one after every `check_every`-th token (32) that is not the
text's last. So every text carries 16 bits of checks, as the 2-byte checksum of the first format did, at the
same cost in bytes, but half of them are read after 4 LM steps instead of at the end. Corruption that leaves a
text's first 4 tokens intact meets the 8-bit end checksum and, besides, a canonical-stream check: the decoder
re-encodes the symbols it decodes (a shadow arithmetic encoder, no LM work) and the stream must be exactly those
bytes — termination bits, zero padding and length — so a corrupt tail that happens to decode an end-of-text
must also end precisely as the coder would have ended it (and a valid stream always does).

Bounded work on any stream (the bound the container format states): a corrupt stream is stopped as soon as its
decoder reads more than 32 bits past the end of its data (a valid one reads at most 31), at the first in-stream
check it fails (after 4 tokens, then every 32; each passes a corrupt stream with probability 1/256), at its
final checksum, or at the token budget (min(1024, 16 + 16 per payload byte)). So a corrupt stream of any length
costs at most 4 LM steps with probability 255/256, 32 with 1 − 2^-16, 64 with 1 − 2^-24; a batch of corrupt
streams stops at the first stream that fails.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import zlib
from dataclasses import dataclass

import numba
import numpy as np

import ssrloc.core.parallel  # noqa: F401  (numba's work-queue layer: its kernels never touch torch's OpenMP threads)
from ssrloc.core.errors import CodecError, UsageError

from .arith import PRECISION as ARITH_BITS
from .arith import Decoder, Encoder
from .lm import CausalLM, load_lm

DEFAULT_CONTEXT = "Describe the object in the image in two lines.\n"
CHECKSUM_BYTES = 1


@dataclass(frozen=True)
class LLMZipConfig:
    context: str = DEFAULT_CONTEXT
    block: int = 16  # captions coded together in lockstep
    threads: int = 2  # torch threads while coding (part of the codec identity)
    precision: int = 24  # log2 of the frequency total
    max_tokens: int = 1024  # per text; a decode that runs past it is corrupt
    tokens_per_byte: int = 16  # and at most 16 + this many tokens per payload byte (bounds corrupt decodes)
    first_check: int = 4  # an 8-bit check of the tokens so far after this many (or after the end of a shorter text)
    check_every: int = 32  # and after every this many tokens of a longer text
    batch_min: int = 8  # blocks of at least this many captions advance in one batch (part of the identity)
    batch_blocks: int = 4  # and at most this many blocks per batch (bounds what one caption's decode runs)


CHECK_LEVELS = 256
_CHECK_CUM = np.arange(CHECK_LEVELS + 1, dtype=np.int64)  # the check symbol is uniform: exactly 8 bits


def _token_check(tokens: list[int]) -> int:
    """The 8-bit check of a text's tokens so far (the low byte of their CRC32)."""
    return zlib.crc32(np.asarray(tokens, np.int64).tobytes()) & 0xFF


def text_tokens(tokenizer, eos_id: int, name: str, max_tokens: int, text: str) -> list[int]:
    """A text's token ids and the end-of-text token, both coders' way: the tokenizer must give the text back exactly
    (else a CodecError), and the text fit max_tokens (else a UsageError)."""
    ids = tokenizer.encode(text, add_special_tokens=False)
    if tokenizer.decode(ids, clean_up_tokenization_spaces=False) != text:
        raise CodecError(f"llmzip: the tokenizer of {name} does not round-trip this text: {text[:40]!r}")
    if len(ids) + 1 > max_tokens:
        raise UsageError(f"llmzip: text of {len(ids)} tokens exceeds max_tokens={max_tokens}")
    return list(ids) + [eos_id]


def _checksum(text: str) -> bytes:
    return (zlib.crc32(text.encode("utf-8")) & 0xFF).to_bytes(CHECKSUM_BYTES, "big")


@contextlib.contextmanager
def _torch_threads(n: int):
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _forward(torch, model, threads: int, **inputs):
    """One forward pass at exactly `threads` torch threads: anything else in the process that sets the OpenMP
    thread count (a library's thread pool starting) is undone first, so every step computes as its twin does."""
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    with torch.inference_mode():
        return model(**inputs)


def quantize(probs: np.ndarray, precision: int) -> np.ndarray:
    """(B, V) probabilities -> (B, V) int64 frequencies, each >= 1, every row summing to 2^precision."""
    total = 1 << precision
    v = probs.shape[1]
    freq = np.floor(probs * (total - v)).astype(np.int64) + 1
    short = total - freq.sum(axis=1)
    freq[np.arange(len(freq)), probs.argmax(axis=1)] += short  # the remainder goes to the mode
    return freq


def _copied_rows(layers: list[tuple], logits, batch: int):
    """A one-row pass's per-layer (keys, values) and logits as `batch` identical rows (views)."""
    return [(k.expand(batch, *k.shape[1:]), v.expand(batch, *v.shape[1:])) for k, v in layers], logits.expand(batch, -1)


class _LockstepLM:
    """Runs B sequences one token per step after a shared context; identical calls on both sides. The context
    is run once on one row and its keys, values and logits copied to every row: its numbers are the same whatever
    the batch size (and cost one row's pass, not B)."""

    def __init__(self, lm: CausalLM, context_ids: list[int], batch: int, threads: int):
        import torch
        from transformers import DynamicCache

        self.torch, self.lm, self.batch, self.threads = torch, lm, batch, threads
        self.past = None
        self.pos = 0
        logits = self._call(torch.tensor([context_ids], dtype=torch.long))  # one full pass, identical on both sides
        layers, logits = _copied_rows([(layer.keys, layer.values) for layer in self.past.layers], logits, batch)
        self.past = DynamicCache()
        for i, (keys, values) in enumerate(layers):
            self.past.update(keys.contiguous(), values.contiguous(), i)
        self._logits = logits.contiguous()

    def _call(self, ids):
        torch = self.torch
        n = ids.shape[1]
        positions = torch.arange(self.pos, self.pos + n, dtype=torch.long).expand(ids.shape[0], n)
        out = _forward(torch, self.lm.model, self.threads, input_ids=ids, past_key_values=self.past, use_cache=True,
                       position_ids=positions)
        self.past = out.past_key_values
        self.pos += n
        return out.logits[:, -1, :]

    def probs(self) -> np.ndarray:
        """(B, V) float64 next-token probabilities for the current position."""
        logits = self._logits.double()
        return self.torch.softmax(logits, dim=-1).numpy()

    def step(self, tokens: np.ndarray) -> None:
        self._logits = self._call(self.torch.as_tensor(tokens.reshape(-1, 1), dtype=self.torch.long))


_BLOCK_SIZES: contextvars.ContextVar[tuple[int, ...] | None] = contextvars.ContextVar("llmzip_blocks", default=None)


def _blocked_sdpa(original):
    """transformers' SDPA attention, run block by block when a lockstep batch of several blocks is active: each
    block attends only to itself. (This keeps blocks independent in meaning; it does not make a block's numbers
    those of the block alone: the matrix products of a batch take kernels chosen by its shape, measured to differ
    in the last bits for a 9-row block in a 41-row batch. Encoder and decoder therefore run the same batches.)"""
    def attention(module, query, key, value, attention_mask, *args, **kwargs):
        import torch

        sizes = _BLOCK_SIZES.get()
        if sizes is None or len(sizes) < 2 or sum(sizes) != query.shape[0]:
            return original(module, query, key, value, attention_mask, *args, **kwargs)
        outs, s = [], 0
        for b in sizes:
            m = attention_mask[s:s + b] if attention_mask is not None and attention_mask.shape[0] > 1 else attention_mask
            outs.append(original(module, query[s:s + b], key[s:s + b], value[s:s + b], m, *args, **kwargs)[0])
            s += b
        return torch.cat(outs, 0), None
    return attention


@contextlib.contextmanager
def _lockstep_attention():
    """While coding: the model's SDPA attention dispatches per lockstep block (`_blocked_sdpa`)."""
    from transformers.modeling_utils import AttentionInterface

    table = AttentionInterface._global_mapping
    original = table["sdpa"]
    table["sdpa"] = _blocked_sdpa(original)
    try:
        yield
    finally:
        table["sdpa"] = original


class _Batch:
    """The lockstep blocks of one coding call advanced together: one forward per step over the rows of every
    block still running (the shared context's one-row pass, copied to every row; attention per block). The numbers
    of a step depend on the batch's composition, which is a function of the caption count alone (`_groups`) and
    of when each block ends (its longest text), so the decoder, running the same batches, computes every step
    exactly as the encoder did. Blocks of fewer than `batch_min` rows run alone (a batch of them gains little)."""

    def __init__(self, zipper: "LLMZip", sizes: list[int]):
        import torch
        from transformers import DynamicCache

        self.torch, self.lm, self.zipper = torch, zipper.lm, zipper
        self.sizes = list(sizes)
        layers, logits = zipper._context(sum(self.sizes))
        self.pos = len(zipper._context_ids)
        self.cache = DynamicCache()
        for i, (keys, values) in enumerate(layers):
            self.cache.update(keys.contiguous(), values.contiguous(), i)
        self._logits = logits.contiguous()

    def probs(self) -> np.ndarray:
        """(R, V) float64 next-token probabilities of every running row."""
        return self.torch.softmax(self._logits.double(), dim=-1).numpy()

    def step(self, tokens: np.ndarray) -> None:
        """Feed one token per running row; the next `probs` are for the position after it."""
        torch = self.torch
        ids = torch.as_tensor(tokens.reshape(-1, 1), dtype=torch.long)
        positions = torch.full((ids.shape[0], 1), self.pos, dtype=torch.long)
        token = _BLOCK_SIZES.set(tuple(self.sizes))
        try:
            out = _forward(torch, self.lm.model, self.zipper.cfg.threads, input_ids=ids, past_key_values=self.cache,
                           use_cache=True, position_ids=positions)
        finally:
            _BLOCK_SIZES.reset(token)
        self.cache = out.past_key_values
        self.pos += 1
        self._logits = out.logits[:, -1, :]
        self.zipper.lm_steps += 1

    def drop(self, blocks: list[int]) -> None:
        """Stop running the blocks at these positions of `sizes` (their rows leave the batch)."""
        keep_rows, r = [], 0
        for b, size in enumerate(self.sizes):
            if b not in blocks:
                keep_rows += range(r, r + size)
            r += size
        idx = self.torch.as_tensor(keep_rows, dtype=self.torch.long)
        for layer in self.cache.layers:
            layer.batch_select_indices(idx)
        self._logits = self._logits.index_select(0, idx)
        self.sizes = [size for b, size in enumerate(self.sizes) if b not in blocks]


class StreamFormat:
    """What both LLMZip coders share of the stream format (the module docstring): the token budget, where the
    in-stream checks fall, and the verification of a stream when its end-of-text decodes. A coder gives `cfg`
    (max_tokens, tokens_per_byte, first_check, check_every), `tokenizer` and `encode_many` / `decode_many`."""

    cfg: object
    tokenizer: object
    _checksum_hint = "corrupt"  # what a failed checksum may mean besides corruption, per coder

    def encode(self, text: str) -> bytes:
        return self.encode_many([text])[0]

    def decode(self, data: bytes) -> str:
        return self.decode_many([data])[0]

    def _token_budget(self, payload_bytes: int) -> int:
        return min(self.cfg.max_tokens, 16 + self.cfg.tokens_per_byte * payload_bytes)

    def _check_follows(self, n_tokens: int, ended: bool) -> bool:
        """Whether a check symbol follows a text's n-th token (the last of them end-of-text or not): after its
        `first_check`-th token (its last, if it has fewer) and after every `check_every`-th that is not its last.
        Encoder and decoder ask the same question."""
        if ended:
            return n_tokens <= self.cfg.first_check
        return n_tokens == self.cfg.first_check or n_tokens % self.cfg.check_every == 0

    def _check(self, toks: list[int], data: bytes, index: int, shadow: Encoder) -> None:
        """A stream, verified the moment its end-of-text token decodes: its checksum, and that it is exactly the
        encoder's stream for the symbols decoded (the shadow encoder's bytes: termination, padding and length
        included, so a corrupt stream that reaches an end-of-text must also end precisely as a valid one does)."""
        text = self.tokenizer.decode(toks[:-1], clean_up_tokenization_spaces=False)
        if _checksum(text) != data[:CHECKSUM_BYTES]:
            raise CodecError(f"llmzip: stream {index} failed its checksum ({self._checksum_hint})")
        if shadow.finish() != data[CHECKSUM_BYTES:]:
            raise CodecError(f"llmzip: stream {index} is not the coder's own stream of its text (corrupt: its "
                             "termination, padding or length differ)")


class LLMZip(StreamFormat):
    """The float coder (`load_text_codec("llmzip-float")`; new containers take the portable one, portable.py):
    `encode(text) -> bytes`, `decode(bytes) -> text`; batched `encode_many` / `decode_many`."""

    name = "llmzip-float"
    portable = False
    _checksum_hint = "corrupt data, or another model / thread count / block size than the encoder's"

    def __init__(self, lm: CausalLM | None = None, cfg: LLMZipConfig = LLMZipConfig()):
        if cfg.block < 1 or cfg.threads < 1 or not 16 <= cfg.precision <= 24 or cfg.check_every < 1 or cfg.batch_min < 1 \
                or cfg.batch_blocks < 1 or not 1 <= cfg.first_check <= cfg.check_every:
            raise UsageError(f"llmzip: impossible settings {cfg}")
        self.lm = lm or load_lm()
        self.cfg = cfg
        self.tokenizer = self.lm.tokenizer
        self._contexts: dict[int, tuple] = {}
        self.lm_steps = 0  # incremental forward passes run (each advances every running row by one token)
        self._context_ids = self.lm.tokenizer.encode(cfg.context, add_special_tokens=False)
        if not self._context_ids:
            bos = self.lm.tokenizer.bos_token_id
            self._context_ids = [int(bos if bos is not None else self.lm.eos_id)]

    @property
    def identity(self) -> str:
        """Fingerprint of everything that must match between encoder and decoder."""
        c = self.cfg
        s = (f"llmzip|arith-wnc32|{self.lm.fingerprint}|{hashlib.sha256(c.context.encode()).hexdigest()}|b{c.block}"
             f"|t{c.threads}|p{c.precision}|c1|h{CHECKSUM_BYTES}f{c.first_check}k{c.check_every}|g{c.batch_min}x{c.batch_blocks}")
        return hashlib.sha256(s.encode()).hexdigest()[:32]

    @property
    def kernels(self) -> str:
        """The float kernel family the LM's probabilities come from (torch version and its CPU capability,
        `ATEN_CPU_CAPABILITY`): the same streams decode only under the same family — float sums in another order
        give other probabilities. Recorded beside the identity in every container, checked before decoding."""
        import torch

        return f"torch {torch.__version__.split('+')[0]} {torch.backends.cpu.get_cpu_capability()}"

    def tokens(self, text: str) -> list[int]:
        return text_tokens(self.lm.tokenizer, self.lm.eos_id, self.lm.name, self.cfg.max_tokens, text)

    # ---------------------------------------------------------------- batched
    def _blocks(self, n: int):
        for s in range(0, n, self.cfg.block):
            yield s, min(n, s + self.cfg.block)

    def _context(self, batch: int):
        """The shared context's pass for `batch` rows: (per layer (keys, values), logits (batch, V)), exactly
        `_LockstepLM`'s (one row's pass, computed once per codec and thread count, copied to every row)."""
        if self.cfg.threads not in self._contexts:
            lm = _LockstepLM(self.lm, self._context_ids, 1, self.cfg.threads)
            self._contexts[self.cfg.threads] = ([(layer.keys, layer.values) for layer in lm.past.layers], lm._logits)
        # (the tensors are never written to: a cache update concatenates into new ones)
        return _copied_rows(*self._contexts[self.cfg.threads], batch)

    def _groups(self, n: int) -> list[list[tuple[int, int]]]:
        """The lockstep blocks of n texts, grouped into what runs as one batch: consecutive blocks of at least
        `batch_min` rows, `batch_blocks` at a time; a smaller (last) block alone. (batch_min > block: every
        block alone.)"""
        blocks = list(self._blocks(n))
        if self.cfg.batch_min > self.cfg.block:
            return [[b] for b in blocks]
        big = [b for b in blocks if b[1] - b[0] >= self.cfg.batch_min]
        k = self.cfg.batch_blocks
        return [big[i:i + k] for i in range(0, len(big), k)] + [[b] for b in blocks if b[1] - b[0] < self.cfg.batch_min]

    def encode_many(self, texts: list[str], progress=None) -> list[bytes]:
        """Every text coded in its lockstep block (`block` texts in order); all blocks advance together."""
        toks = [self.tokens(t) for t in texts]
        encoders = [Encoder() for _ in texts]
        eos, done_texts = self.lm.eos_id, 0
        with _torch_threads(self.cfg.threads), _lockstep_attention():
            for group in self._groups(len(texts)):
                run = _Batch(self, [e - s for s, e in group])
                active = list(group)
                steps = {blk: max(len(toks[i]) for i in range(*blk)) for blk in active}
                t = 0
                while active:
                    rows = [i for s, e in active for i in range(s, e)]
                    syms = np.array([toks[i][t] if t < len(toks[i]) else -1 for i in rows], np.int64)
                    lo, hi = intervals(run.probs(), syms, self.cfg.precision)
                    for r, i in enumerate(rows):
                        if syms[r] >= 0:
                            encoders[i].encode(int(lo[r]), int(hi[r]), 1 << self.cfg.precision)
                            if self._check_follows(t + 1, t + 1 == len(toks[i])):
                                v = _token_check(toks[i][:t + 1])
                                encoders[i].encode(v, v + 1, CHECK_LEVELS)
                    done = [k for k, blk in enumerate(active) if t + 1 >= steps[blk]]
                    if done:
                        done_texts += sum(active[k][1] - active[k][0] for k in done)
                        active = [blk for k, blk in enumerate(active) if k not in done]
                        if active:
                            run.drop(done)
                        if progress:
                            progress(done_texts, len(texts))
                    if active:
                        run.step(np.array([toks[i][t] if t < len(toks[i]) else eos for s, e in active for i in range(s, e)]))
                    t += 1
        out = []
        for i, text in enumerate(texts):
            payload = encoders[i].finish()
            if len(toks[i]) > self._token_budget(len(payload)):
                raise CodecError(f"llmzip: text {i} is {len(toks[i])} tokens in {len(payload)} bytes, more "
                                 f"than the decoder's budget of {self.cfg.tokens_per_byte} tokens per byte")
            out.append(_checksum(text) + payload)
        return out

    def decode_many(self, streams: list[bytes], progress=None) -> list[str]:
        """The inverse of `encode_many`, block by block in the encoder's grouping; a stream that does not decode
        to its checksum, reads past its data or runs past its token budget is a CodecError naming it."""
        return self._decode_groups(streams, self._groups(len(streams)), progress)

    def _decode_groups(self, streams: list[bytes], groups: list[list[tuple[int, int]]], progress=None) -> list[str]:
        """Decode the streams of these batches of `_groups(len(streams))` (the others come back empty)."""
        for k, data in enumerate(streams):
            if len(data) < CHECKSUM_BYTES:
                raise CodecError(f"llmzip: stream {k} is {len(data)} bytes, shorter than its checksum")
        decoders = [Decoder(d[CHECKSUM_BYTES:]) for d in streams]
        shadows = [Encoder() for _ in streams]  # what the encoder codes for the symbols decoded so far
        budget = [self._token_budget(len(d) - CHECKSUM_BYTES) for d in streams]
        toks: list[list[int]] = [[] for _ in streams]
        finished = [False] * len(streams)
        eos, done_texts = self.lm.eos_id, 0
        with _torch_threads(self.cfg.threads), _lockstep_attention():
            for group in groups:
                run = _Batch(self, [e - s for s, e in group])
                active = list(group)
                for t in range(self.cfg.max_tokens):
                    rows = [i for s, e in active for i in range(s, e)]
                    probs = run.probs()
                    step = []
                    for r, i in enumerate(rows):
                        if finished[i]:
                            step.append(eos)
                            continue
                        tk, lo, hi = decode_symbol(decoders[i], probs[r], self.cfg.precision)
                        if decoders[i].overrun > ARITH_BITS:
                            raise CodecError(f"llmzip: stream {i} is corrupt (it decodes past the end of its data)")
                        shadows[i].encode(lo, hi, 1 << self.cfg.precision)
                        toks[i].append(tk)
                        finished[i] = tk == eos
                        if self._check_follows(len(toks[i]), finished[i]):
                            v = _token_check(toks[i])
                            if decoders[i].decode(_CHECK_CUM) != v:
                                raise CodecError(f"llmzip: stream {i} is corrupt (its check after {len(toks[i])} "
                                                 "tokens does not match)")
                            shadows[i].encode(v, v + 1, CHECK_LEVELS)
                        if finished[i]:
                            self._check(toks[i], streams[i], i, shadows[i])
                        elif len(toks[i]) >= budget[i]:
                            raise CodecError(f"llmzip: stream {i} decodes past its token budget (corrupt)")
                        step.append(tk)
                    done = [k for k, (s, e) in enumerate(active) if all(finished[s:e])]
                    if done:
                        done_texts += sum(active[k][1] - active[k][0] for k in done)
                        keep = [k for k in range(len(active)) if k not in done]
                        sizes = [active[k][1] - active[k][0] for k in range(len(active))]
                        step = [tk for k in keep for tk in step[sum(sizes[:k]):sum(sizes[:k + 1])]]
                        active = [active[k] for k in keep]
                        if active:
                            run.drop(done)
                        if progress:
                            progress(done_texts, len(streams))
                    if not active:
                        break
                    run.step(np.array(step))
                else:
                    raise CodecError(f"llmzip: a stream in blocks {active[0][0]}..{active[-1][1] - 1} ran past "
                                     f"{self.cfg.max_tokens} tokens (corrupt)")
        return [self.lm.tokenizer.decode(tk[:-1], clean_up_tokenization_spaces=False) for tk in toks]

    def decode_at(self, streams: list[bytes], index: int) -> str:
        """One caption of a map: only the batch its stream was coded in is decoded (`_groups`: at most
        `batch_blocks` blocks). A batch's numbers depend on its composition, so no smaller part of it can be
        decoded on its own."""
        if not 0 <= index < len(streams):
            raise IndexError(f"caption {index} of {len(streams)}")
        for group in self._groups(len(streams)):
            a, b = group[0][0], group[-1][1]
            if a <= index < b:
                return self._decode_groups(streams, [group])[index]
        raise AssertionError("unreachable: the groups cover every index")

    def ideal_bits(self, texts: list[str]) -> np.ndarray:
        """Per text: sum of -log2 p(token) under the LM (the same lockstep computation as coding)."""
        bits = np.zeros(len(texts))
        toks = [self.tokens(t) for t in texts]
        with _torch_threads(self.cfg.threads), _lockstep_attention():
            for group in self._groups(len(texts)):
                run = _Batch(self, [e - s for s, e in group])
                rows = [i for s, e in group for i in range(s, e)]
                for t in range(max(len(toks[i]) for i in rows)):
                    p = run.probs()
                    for r, i in enumerate(rows):
                        if t < len(toks[i]):
                            bits[i] -= np.log2(p[r, toks[i][t]])
                    run.step(np.array([toks[i][t] if t < len(toks[i]) else self.lm.eos_id for i in rows]))
        return bits


@numba.njit(parallel=True, cache=True, fastmath=False)
def _intervals_kernel(probs, syms, precision):  # pragma: no cover (compiled)
    """Per row r: the cumulative-frequency interval [lo, hi) of symbol syms[r] (-1: none) under `quantize`'s
    frequencies of probs[r] (floor(p (2^precision − V)) + 1, the remainder to the first most probable symbol),
    without materialising the table. The same integers as _cumulative(quantize(probs)), bit for bit."""
    R, V = probs.shape
    total = np.int64(1) << precision
    scale = float(total - V)
    lo = np.zeros(R, np.int64)
    hi = np.zeros(R, np.int64)
    for r in numba.prange(R):
        sym = syms[r]
        if sym < 0:
            continue
        acc = np.int64(0)
        below = np.int64(0)
        f_sym = np.int64(0)
        best, arg = -1.0, 0
        for v in range(V):
            p = probs[r, v]
            f = np.int64(np.floor(p * scale)) + 1
            if v < sym:
                below += f
            elif v == sym:
                f_sym = f
            acc += f
            if p > best:
                best, arg = p, v
        short = total - acc
        if arg < sym:
            below += short
        elif arg == sym:
            f_sym += short
        lo[r], hi[r] = below, below + f_sym
    return lo, hi


def intervals(probs: np.ndarray, syms: np.ndarray, precision: int) -> tuple[np.ndarray, np.ndarray]:
    """(R, V) float64 probabilities, (R,) symbols (-1: skip) -> their [lo, hi) of 2^precision, as the coder uses."""
    return _intervals_kernel(np.ascontiguousarray(probs, np.float64), np.ascontiguousarray(syms, np.int64), precision)


def decode_symbol(decoder: Decoder, probs: np.ndarray, precision: int) -> tuple[int, int, int]:
    """The next symbol of `decoder` under `quantize`'s frequencies of probs (V,), and its [lo, hi) of 2^precision."""
    cum = _cumulative(quantize(probs[None, :], precision))[0]
    sym = decoder.decode(cum)
    return sym, int(cum[sym]), int(cum[sym + 1])


def _cumulative(freq: np.ndarray) -> np.ndarray:
    """(B, V) frequencies -> (B, V + 1) cumulative, column 0 zero (Python ints fit: totals are 2^24)."""
    cum = np.zeros((freq.shape[0], freq.shape[1] + 1), np.int64)
    np.cumsum(freq, axis=1, out=cum[:, 1:])
    return cum
