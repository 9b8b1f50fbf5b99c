"""An exact binary arithmetic coder (Witten, Neal & Cleary 1987) over integer frequency tables, terminated at
byte granularity (the decoder reads zeros past the end).

Costs about −log2 p per symbol plus at most 2 bits of termination and 7 of byte padding; in practice the
stream is within one byte of the ideal code length. The decoder counts the bits it reads past the end of
its data: a valid stream never needs more than `PRECISION` of them, so a corrupt stream, which keeps
decoding garbage, is caught within a few symbols instead of running to a token budget.

    enc = Encoder(); enc.encode(lo, hi, total) ...; data = enc.finish()
    dec = Decoder(data); s = dec.decode(cum)  # cum: (V + 1,) cumulative frequencies, cum[-1] = total
"""

from __future__ import annotations

import numpy as np

PRECISION = 32
TOP = (1 << PRECISION) - 1
HALF = 1 << (PRECISION - 1)
QUARTER = 1 << (PRECISION - 2)
MAX_TOTAL = 1 << (PRECISION - 2)  # frequency totals must not exceed this


class Encoder:
    def __init__(self):
        self.low, self.high, self.pending = 0, TOP, 0
        self.bits: list[int] = []

    def _emit(self, bit: int) -> None:
        self.bits.append(bit)
        if self.pending:
            self.bits.extend([1 - bit] * self.pending)
            self.pending = 0

    def encode(self, lo: int, hi: int, total: int) -> None:
        """Code the symbol whose cumulative frequency interval is [lo, hi) of `total`."""
        if not 0 <= lo < hi <= total <= MAX_TOTAL:
            raise ValueError(f"arith: bad frequency interval [{lo}, {hi}) of {total} (max total {MAX_TOTAL})")
        span = self.high - self.low + 1
        self.high = self.low + span * hi // total - 1
        self.low = self.low + span * lo // total
        while True:
            if self.high < HALF:
                self._emit(0)
            elif self.low >= HALF:
                self._emit(1)
                self.low -= HALF
                self.high -= HALF
            elif self.low >= QUARTER and self.high < 3 * QUARTER:
                self.pending += 1
                self.low -= QUARTER
                self.high -= QUARTER
            else:
                break
            self.low, self.high = 2 * self.low, 2 * self.high + 1

    def finish(self) -> bytes:
        self.pending += 1
        self._emit(0 if self.low < QUARTER else 1)
        bits = self.bits + [0] * (-len(self.bits) % 8)
        out = np.packbits(np.asarray(bits, np.uint8)).tobytes() if bits else b""
        # Trailing zero bytes are kept: dropping them would save ~1/256 B per stream but make the bound on
        # bits read past the end (what catches corrupt data) depend on how many were dropped.
        return out


class Decoder:
    def __init__(self, data: bytes):
        self.bits = np.unpackbits(np.frombuffer(bytes(data), np.uint8)).tolist()
        self.pos = 0
        self.low, self.high, self.value = 0, TOP, 0
        for _ in range(PRECISION):
            self.value = 2 * self.value + self._bit()

    def _bit(self) -> int:
        b = self.bits[self.pos] if self.pos < len(self.bits) else 0
        self.pos += 1
        return b

    @property
    def overrun(self) -> int:
        """Bits read past the end of the data (zeros). A valid stream stays within PRECISION."""
        return max(0, self.pos - len(self.bits))

    def decode(self, cum: np.ndarray) -> int:
        """The next symbol under cumulative frequencies cum (V + 1,), cum[0] = 0, cum[-1] = total."""
        total = int(cum[-1])
        sym = int(np.searchsorted(cum, self.target(total), side="right")) - 1
        self.consume(int(cum[sym]), int(cum[sym + 1]), total)
        return sym

    def target(self, total: int) -> int:
        """The count in [0, total) the next symbol's interval [lo, hi) must hold (then `consume` it)."""
        return ((self.value - self.low + 1) * total - 1) // (self.high - self.low + 1)

    def consume(self, lo: int, hi: int, total: int) -> None:
        """Take the symbol of interval [lo, hi) of total (the one holding `target(total)`) off the stream."""
        span = self.high - self.low + 1
        self.high = self.low + span * hi // total - 1
        self.low = self.low + span * lo // total
        while True:
            if self.high < HALF:
                pass
            elif self.low >= HALF:
                self.low -= HALF
                self.high -= HALF
                self.value -= HALF
            elif self.low >= QUARTER and self.high < 3 * QUARTER:
                self.low -= QUARTER
                self.high -= QUARTER
                self.value -= QUARTER
            else:
                break
            self.low, self.high = 2 * self.low, 2 * self.high + 1
            self.value = 2 * self.value + self._bit()
