"""LLMZip (Valmeekam et al. 2023): lossless text coding with a causal LM's next-token distribution
driving an arithmetic coder (`arith.py`: exact, byte-terminated).

Determinism is the whole game. Logits differ between a full forward pass and a cached incremental one
(|Δ| ~ 4e-5) and between torch thread counts, so:
- one step function (`_LockstepLM.step`) computes every position's distribution, for encoder and decoder
  alike: the same batch shape (a block of captions formed identically from their order), the same
  incremental KV-cached calls, a fixed torch thread count set for the duration of coding;
- probabilities are quantized to integer frequencies (every token >= 1 count, total 2^PRECISION);
- every stream carries a 16-bit checksum of its text; a decode that does not reproduce it raises
  `CodecError`. Wrong text is never returned.

Stream layout: 2 bytes checksum (big-endian, low 16 bits of CRC32 of the UTF-8 text), then the arithmetic
coder's bytes (`arith.py`; the decoder reads zeros past the end). The end of text is
coded as the LM's end-of-sequence token: no length field. A corrupt stream is stopped as soon as its
decoder reads more than 32 bits past the end of the data (a valid one reads at most 31), or at the token budget.
"""

from __future__ import annotations

import contextlib
import hashlib
import zlib
from dataclasses import dataclass

import numpy as np

from ssrloc.core.errors import CodecError, UsageError

from .arith import PRECISION as ARITH_BITS
from .arith import Decoder, Encoder
from .lm import CausalLM, load_lm

DEFAULT_CONTEXT = "Describe the object in the image in two lines.\n"
CHECKSUM_BYTES = 2


@dataclass(frozen=True)
class LLMZipConfig:
    context: str = DEFAULT_CONTEXT
    block: int = 16  # captions coded together in lockstep
    threads: int = 2  # torch threads while coding (part of the codec identity)
    precision: int = 24  # log2 of the frequency total
    max_tokens: int = 1024  # per text; a decode that runs past it is corrupt
    tokens_per_byte: int = 16  # and at most 16 + this many tokens per payload byte (bounds corrupt decodes)


def _checksum(text: str) -> bytes:
    return (zlib.crc32(text.encode("utf-8")) & 0xFFFF).to_bytes(2, "big")


@contextlib.contextmanager
def _torch_threads(n: int):
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def quantize(probs: np.ndarray, precision: int) -> np.ndarray:
    """(B, V) probabilities -> (B, V) int64 frequencies, each >= 1, every row summing to 2^precision."""
    total = 1 << precision
    v = probs.shape[1]
    freq = np.floor(probs * (total - v)).astype(np.int64) + 1
    short = total - freq.sum(axis=1)
    freq[np.arange(len(freq)), probs.argmax(axis=1)] += short  # the remainder goes to the mode
    return freq


class _LockstepLM:
    """Runs B sequences one token per step after a shared context; identical calls on both sides."""

    def __init__(self, lm: CausalLM, context_ids: list[int], batch: int):
        import torch

        self.torch, self.lm, self.batch = torch, lm, batch
        ids = torch.tensor([context_ids] * batch, dtype=torch.long)
        self.past = None
        self.pos = 0
        self._logits = self._call(ids)  # the shared context: one full pass, identical on both sides

    def _call(self, ids):
        torch = self.torch
        n = ids.shape[1]
        positions = torch.arange(self.pos, self.pos + n, dtype=torch.long).expand(ids.shape[0], n)
        with torch.inference_mode():
            out = self.lm.model(input_ids=ids, past_key_values=self.past, use_cache=True, position_ids=positions)
        self.past = out.past_key_values
        self.pos += n
        return out.logits[:, -1, :]

    def probs(self) -> np.ndarray:
        """(B, V) float64 next-token probabilities for the current position."""
        logits = self._logits.double()
        return self.torch.softmax(logits, dim=-1).numpy()

    def step(self, tokens: np.ndarray) -> None:
        self._logits = self._call(self.torch.as_tensor(tokens.reshape(-1, 1), dtype=self.torch.long))


class LLMZip:
    """`encode(text) -> bytes`, `decode(bytes) -> text`; batched `encode_many` / `decode_many`."""

    name = "llmzip"

    def __init__(self, lm: CausalLM | None = None, cfg: LLMZipConfig = LLMZipConfig()):
        if cfg.block < 1 or cfg.threads < 1 or not 16 <= cfg.precision <= 24:
            raise UsageError(f"llmzip: impossible settings {cfg}")
        self.lm = lm or load_lm()
        self.cfg = cfg
        self._context_ids = self.lm.tokenizer.encode(cfg.context, add_special_tokens=False)
        if not self._context_ids:
            bos = self.lm.tokenizer.bos_token_id
            self._context_ids = [int(bos if bos is not None else self.lm.eos_id)]

    @property
    def identity(self) -> str:
        """Fingerprint of everything that must match between encoder and decoder."""
        c = self.cfg
        s = (f"llmzip|arith-wnc32|{self.lm.fingerprint}|{hashlib.sha256(c.context.encode()).hexdigest()}|b{c.block}"
             f"|t{c.threads}|p{c.precision}")
        return hashlib.sha256(s.encode()).hexdigest()[:32]

    def tokens(self, text: str) -> list[int]:
        ids = self.lm.tokenizer.encode(text, add_special_tokens=False)
        if self.lm.tokenizer.decode(ids, clean_up_tokenization_spaces=False) != text:
            raise CodecError(f"llmzip: the tokenizer of {self.lm.name} does not round-trip this text: {text[:40]!r}")
        if len(ids) + 1 > self.cfg.max_tokens:
            raise UsageError(f"llmzip: text of {len(ids)} tokens exceeds max_tokens={self.cfg.max_tokens}")
        return list(ids) + [self.lm.eos_id]

    # ---------------------------------------------------------------- single
    def encode(self, text: str) -> bytes:
        return self.encode_many([text])[0]

    def decode(self, data: bytes) -> str:
        return self.decode_many([data])[0]

    # ---------------------------------------------------------------- batched
    def _blocks(self, n: int):
        for s in range(0, n, self.cfg.block):
            yield s, min(n, s + self.cfg.block)

    def _token_budget(self, payload_bytes: int) -> int:
        return min(self.cfg.max_tokens, 16 + self.cfg.tokens_per_byte * payload_bytes)

    def _teacher_forced(self, toks: list[list[int]]):
        """Yield (t, probs (B, V)) for every position of a block whose tokens are known (encoder side)."""
        lm = _LockstepLM(self.lm, self._context_ids, len(toks))
        steps = max(len(t) for t in toks)
        for t in range(steps):
            yield t, lm.probs()
            if t + 1 < steps:
                lm.step(np.array([tk[t] if t < len(tk) else self.lm.eos_id for tk in toks]))

    def encode_many(self, texts: list[str], progress=None) -> list[bytes]:
        out: list[bytes] = []
        with _torch_threads(self.cfg.threads):
            for s, e in self._blocks(len(texts)):
                toks = [self.tokens(t) for t in texts[s:e]]
                encoders = [Encoder() for _ in toks]
                for t, probs in self._teacher_forced(toks):
                    cum = _cumulative(quantize(probs, self.cfg.precision))
                    for r, tk in enumerate(toks):
                        if t < len(tk):
                            encoders[r].encode(int(cum[r, tk[t]]), int(cum[r, tk[t] + 1]), int(cum[r, -1]))
                for r, text in enumerate(texts[s:e]):
                    payload = encoders[r].finish()
                    if len(toks[r]) > self._token_budget(len(payload)):
                        raise CodecError(f"llmzip: text {s + r} is {len(toks[r])} tokens in {len(payload)} bytes, more "
                                         f"than the decoder's budget of {self.cfg.tokens_per_byte} tokens per byte")
                    out.append(_checksum(text) + payload)
                if progress:
                    progress(e, len(texts))
        return out

    def decode_many(self, streams: list[bytes], progress=None) -> list[str]:
        texts: list[str] = []
        with _torch_threads(self.cfg.threads):
            for s, e in self._blocks(len(streams)):
                block = streams[s:e]
                for k, data in enumerate(block):
                    if len(data) < CHECKSUM_BYTES:
                        raise CodecError(f"llmzip: stream {s + k} is {len(data)} bytes, shorter than its checksum")
                decoders = [Decoder(d[CHECKSUM_BYTES:]) for d in block]
                lm = _LockstepLM(self.lm, self._context_ids, e - s)
                toks: list[list[int]] = [[] for _ in block]
                done = [False] * len(block)
                budget = [self._token_budget(len(d) - CHECKSUM_BYTES) for d in block]
                for t in range(self.cfg.max_tokens):
                    cum = _cumulative(quantize(lm.probs(), self.cfg.precision))
                    step_tokens = []
                    for r in range(len(block)):
                        if done[r]:
                            step_tokens.append(self.lm.eos_id)
                            continue
                        tk = decoders[r].decode(cum[r])
                        if decoders[r].overrun > ARITH_BITS:
                            raise CodecError(f"llmzip: stream {s + r} is corrupt (it decodes past the end of its data)")
                        toks[r].append(tk)
                        done[r] = tk == self.lm.eos_id
                        if done[r]:
                            self._check(toks[r], block[r], s + r)
                        elif len(toks[r]) >= budget[r]:
                            raise CodecError(f"llmzip: stream {s + r} decodes past its token budget (corrupt)")
                        step_tokens.append(tk)
                    if all(done):
                        break
                    lm.step(np.array(step_tokens))
                else:
                    raise CodecError(f"llmzip: a stream in block {s}..{e - 1} ran past {self.cfg.max_tokens} tokens (corrupt)")
                texts += [self.lm.tokenizer.decode(tk[:-1], clean_up_tokenization_spaces=False) for tk in toks]
                if progress:
                    progress(e, len(streams))
        return texts

    def decode_at(self, streams: list[bytes], index: int) -> str:
        """One caption of a map without decoding the others: only its lockstep block (at most `block`
        streams, the same grouping the encoder used) is decoded."""
        if not 0 <= index < len(streams):
            raise IndexError(f"caption {index} of {len(streams)}")
        s = index - index % self.cfg.block
        return self.decode_many(streams[s:s + self.cfg.block])[index - s]

    def _check(self, toks: list[int], data: bytes, index: int) -> None:
        """A stream's checksum, verified the moment its end-of-text token decodes."""
        text = self.lm.tokenizer.decode(toks[:-1], clean_up_tokenization_spaces=False)
        if _checksum(text) != data[:CHECKSUM_BYTES]:
            raise CodecError(f"llmzip: stream {index} failed its checksum (corrupt data, or another "
                             f"model / thread count / block size than the encoder's)")

    def ideal_bits(self, texts: list[str]) -> np.ndarray:
        """Per text: sum of -log2 p(token) under the LM (the same lockstep computation as coding)."""
        bits = np.zeros(len(texts))
        with _torch_threads(self.cfg.threads):
            for s, e in self._blocks(len(texts)):
                toks = [self.tokens(t) for t in texts[s:e]]
                for t, p in self._teacher_forced(toks):
                    for r, tk in enumerate(toks):
                        if t < len(tk):
                            bits[s + r] -= np.log2(p[r, tk[t]])
        return bits


def _cumulative(freq: np.ndarray) -> np.ndarray:
    """(B, V) frequencies -> (B, V + 1) cumulative, column 0 zero (Python ints fit: totals are 2^24)."""
    cum = np.zeros((freq.shape[0], freq.shape[1] + 1), np.int64)
    np.cumsum(freq, axis=1, out=cum[:, 1:])
    return cum
