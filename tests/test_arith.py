"""The binary arithmetic coder behind LLMZip, without the LM: exact round trips over random frequency tables,
size within a byte of the ideal code length, the bound on bits read past the end that catches corrupt
streams."""

import numpy as np
import pytest

from ssrloc.compression.arith import MAX_TOTAL, PRECISION, Decoder, Encoder


def _streams(n, rng, vocab=50, length=(0, 60)):
    out = []
    for _ in range(n):
        freq = rng.integers(1, 1000, size=vocab) ** 2  # skewed tables, every symbol >= 1 count
        cum = np.concatenate([[0], np.cumsum(freq)])
        assert cum[-1] <= MAX_TOTAL
        p = freq / freq.sum()
        syms = rng.choice(vocab, size=int(rng.integers(*length)), p=p)
        out.append((cum, syms, float(-np.log2(p[syms]).sum())))
    return out


def _encode(cum, syms):
    enc = Encoder()
    for s in syms:
        enc.encode(int(cum[s]), int(cum[s + 1]), int(cum[-1]))
    return enc.finish()


def _decode(data, cum, n):
    dec = Decoder(data)
    out = [dec.decode(cum) for _ in range(n)]
    return out, dec.overrun


def test_round_trip_size_and_overrun_bound():
    rng = np.random.default_rng(0)
    total, ideal, max_overrun = 0, 0.0, 0
    for cum, syms, bits in _streams(200, rng):
        data = _encode(cum, syms)
        out, overrun = _decode(data, cum, len(syms))
        assert out == list(syms)
        total += len(data)
        ideal += bits / 8
        max_overrun = max(max_overrun, overrun)
        assert len(data) <= bits / 8 + 2  # <= 2 termination bits + 7 padding bits over -log2 p
    assert max_overrun < PRECISION  # what lets llmzip reject a stream that reads more than PRECISION bits
    assert total / 200 <= ideal / 200 + 1.0, (total / 200, ideal / 200)


def test_corrupt_streams_decode_differently_or_overrun():
    """A flipped bit changes the decoded symbols (caught upstream by the checksum) or leaves them unchanged
    only when it sits in bits the decoder never needed; it never crashes."""
    rng = np.random.default_rng(1)
    changed = 0
    for cum, syms, _ in _streams(50, rng, length=(20, 40)):
        data = bytearray(_encode(cum, syms))
        i = int(rng.integers(len(data)))
        data[i] ^= 1 << int(rng.integers(8))
        out, _ = _decode(bytes(data), cum, len(syms))
        changed += out != list(syms)
    assert changed >= 45


def test_frequency_interval_must_be_valid():
    enc = Encoder()
    with pytest.raises(ValueError):
        enc.encode(5, 5, 10)
