"""LLMZip: single-bit flips in the tail of caption streams (past byte 3), each stream coded and decoded alone:
how each corrupted copy is refused (overrun, in-stream check, checksum, canonical-stream check), and that none
decodes to a wrong text.

    python benchmarks/llmzip_flips.py      # ~2 min: 8 captions x 8 flips
"""
from __future__ import annotations

import collections
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from test_llmzip import _captions  # noqa: E402

from ssrloc import CodecError  # noqa: E402
from ssrloc.compression import load_text_codec  # noqa: E402

REASONS = {"checksum": "checksum", "own stream": "canonical-stream check", "check after": "in-stream check",
           "past the end": "overrun", "token budget": "token budget"}


def main() -> None:
    z = load_text_codec("llmzip")
    rng = np.random.default_rng(5)
    reasons, wrong, n = collections.Counter(), 0, 0
    for text in _captions(8, seed=3):
        s = z.encode(text)
        for _ in range(8):
            b = bytearray(s)
            b[int(rng.integers(3, len(s)))] ^= 1 << int(rng.integers(8))
            n += 1
            try:
                wrong += z.decode(bytes(b)) != text
                reasons["decoded the right text"] += 1
            except CodecError as e:
                reasons[next((v for k, v in REASONS.items() if k in str(e)), str(e)[:40])] += 1
    print(f"{n} flips, {wrong} wrong texts; " + ", ".join(f"{k} {v}" for k, v in reasons.most_common()))


if __name__ == "__main__":
    main()
