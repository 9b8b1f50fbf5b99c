"""The first LLMZip coder, one lockstep block at a time (as landed before the batched coder), with the stream
format of since (a 1-byte checksum, in-stream checks after `first_check` tokens and every `check_every`): the
reference a batch of one block must reproduce byte for byte (tests/test_llmzip.py, benchmarks/bench_llmzip.py)."""

from __future__ import annotations

import numpy as np

from ssrloc.compression.arith import Encoder
from ssrloc.compression.llmzip import CHECK_LEVELS, _checksum, _cumulative, _LockstepLM, _token_check, _torch_threads, quantize


def encode_blockwise(z, texts: list[str]) -> list[bytes]:
    out: list[bytes] = []
    with _torch_threads(z.cfg.threads):
        for s in range(0, len(texts), z.cfg.block):
            block = texts[s:s + z.cfg.block]
            toks = [z.tokens(t) for t in block]
            encoders = [Encoder() for _ in toks]
            lm = _LockstepLM(z.lm, z._context_ids, len(toks), z.cfg.threads)
            steps = max(len(t) for t in toks)
            for t in range(steps):
                cum = _cumulative(quantize(lm.probs(), z.cfg.precision))
                for r, tk in enumerate(toks):
                    if t < len(tk):
                        encoders[r].encode(int(cum[r, tk[t]]), int(cum[r, tk[t] + 1]), int(cum[r, -1]))
                        c = t + 1
                        if c == min(z.cfg.first_check, len(tk)) or (c % z.cfg.check_every == 0 and c < len(tk)):
                            v = _token_check(tk[:t + 1])
                            encoders[r].encode(v, v + 1, CHECK_LEVELS)
                if t + 1 < steps:
                    lm.step(np.array([tk[t] if t < len(tk) else z.lm.eos_id for tk in toks]))
            out += [_checksum(text) + e.finish() for text, e in zip(block, encoders)]
    return out
