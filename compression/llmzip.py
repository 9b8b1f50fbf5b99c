"""LLMZip (Valmeekam et al. 2023): lossless text coding with a causal LM's next-token distribution
driving a range coder (the `constriction` package).

Determinism is the whole game. Logits differ between a full forward pass and a cached incremental one
(|Δ| ~ 4e-5) and between torch thread counts, so:
- one step function (`_LockstepLM.step`) computes every position's distribution, for encoder and decoder
  alike: the same batch shape (a block of captions formed identically from their order), the same
  incremental KV-cached calls, a fixed torch thread count set for the duration of coding;
- probabilities are quantized to integer frequencies (every token >= 1 count, total 2^PRECISION);
- every stream carries a 16-bit checksum of its text; a decode that does not reproduce it raises
  `CodecError`. Wrong text is never returned.

Stream layout: 2 bytes checksum (big-endian, low 16 bits of CRC32 of the UTF-8 text), then the range
coder's 32-bit words as little-endian bytes with trailing zero bytes dropped (the decoder pads zeros).
The end of text is coded as the LM's end-of-sequence token: no length field.
"""

from __future__ import annotations

import contextlib
import hashlib
import zlib
from dataclasses import dataclass

import numpy as np

from ssrloc.core.errors import CodecError, UsageError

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
        s = f"llmzip|{self.lm.fingerprint}|{hashlib.sha256(c.context.encode()).hexdigest()}|b{c.block}|t{c.threads}|p{c.precision}"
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

    def encode_many(self, texts: list[str]) -> list[bytes]:
        import constriction

        out: list[bytes] = []
        with _torch_threads(self.cfg.threads):
            for s, e in self._blocks(len(texts)):
                toks = [self.tokens(t) for t in texts[s:e]]
                encoders = [constriction.stream.queue.RangeEncoder() for _ in toks]
                for t, probs in self._teacher_forced(toks):
                    freq = quantize(probs, self.cfg.precision)
                    for r, tk in enumerate(toks):
                        if t < len(tk):
                            encoders[r].encode(tk[t], _model(freq[r]))
                for r, text in enumerate(texts[s:e]):
                    payload = encoders[r].get_compressed().astype("<u4").tobytes().rstrip(b"\x00")
                    if len(toks[r]) > self._token_budget(len(payload)):
                        raise CodecError(f"llmzip: text {s + r} is {len(toks[r])} tokens in {len(payload)} bytes, more "
                                         f"than the decoder's budget of {self.cfg.tokens_per_byte} tokens per byte")
                    out.append(_checksum(text) + payload)
        return out

    def decode_many(self, streams: list[bytes]) -> list[str]:
        import constriction

        texts: list[str] = []
        with _torch_threads(self.cfg.threads):
            for s, e in self._blocks(len(streams)):
                block = streams[s:e]
                decoders = []
                for k, data in enumerate(block):
                    if len(data) < CHECKSUM_BYTES:
                        raise CodecError(f"llmzip: stream {s + k} is {len(data)} bytes, shorter than its checksum")
                    payload = data[CHECKSUM_BYTES:]
                    payload += b"\x00" * (-len(payload) % 4)
                    words = np.frombuffer(payload, dtype="<u4").astype(np.uint32)
                    decoders.append(constriction.stream.queue.RangeDecoder(words))
                lm = _LockstepLM(self.lm, self._context_ids, e - s)
                toks: list[list[int]] = [[] for _ in block]
                done = [False] * len(block)
                budget = [self._token_budget(len(d) - CHECKSUM_BYTES) for d in block]
                for t in range(self.cfg.max_tokens):
                    freq = quantize(lm.probs(), self.cfg.precision)
                    step_tokens = []
                    for r in range(len(block)):
                        if done[r]:
                            step_tokens.append(self.lm.eos_id)
                            continue
                        try:
                            tk = int(decoders[r].decode(_model(freq[r])))
                        except Exception as ex:  # constriction reports invalid data as various errors
                            raise CodecError(f"llmzip: stream {s + r} is corrupt ({ex})") from None
                        toks[r].append(tk)
                        done[r] = tk == self.lm.eos_id
                        if not done[r] and len(toks[r]) >= budget[r]:
                            raise CodecError(f"llmzip: stream {s + r} decodes past its token budget (corrupt)")
                        step_tokens.append(tk)
                    if all(done):
                        break
                    lm.step(np.array(step_tokens))
                else:
                    raise CodecError(f"llmzip: a stream in block {s}..{e - 1} ran past {self.cfg.max_tokens} tokens (corrupt)")
                for r, data in enumerate(block):
                    text = self.lm.tokenizer.decode(toks[r][:-1], clean_up_tokenization_spaces=False)
                    if _checksum(text) != data[:CHECKSUM_BYTES]:
                        raise CodecError(f"llmzip: stream {s + r} failed its checksum (corrupt data, or another "
                                         f"model / thread count / block size than the encoder's)")
                    texts.append(text)
        return texts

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


def _model(freq: np.ndarray):
    import constriction

    return constriction.stream.model.Categorical(freq.astype(np.float64) / float(freq.sum()), perfect=False)
