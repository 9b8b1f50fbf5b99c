"""What the CLI draws and prints: progress bars on stderr, result lines and the --json line on stdout."""

from __future__ import annotations

import dataclasses
import json
import os
import sys

from ssrloc.core.io import strict_json


class Bars:
    """tqdm bars keyed by label, on stderr; off with --quiet or when stderr is not a terminal
    (SSRLOC_PROGRESS=1 forces them on)."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled and (sys.stderr.isatty() or os.environ.get("SSRLOC_PROGRESS") == "1")
        self.bars = {}

    def __call__(self, label: str, i: int, n: int) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        bar = self.bars.get(label)
        if bar is None or bar.total != n or bar.n > i:
            if bar is not None:
                bar.close()
            bar = self.bars[label] = tqdm(total=n, desc=label, leave=False, file=sys.stderr, dynamic_ncols=True)
        bar.update(i - bar.n)
        if i >= n:
            bar.close()
            self.bars.pop(label, None)

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()
        self.bars.clear()


def emit(as_json: bool, summary, lines: list[str]) -> None:
    for line in lines:
        print(line)
    if as_json:
        if dataclasses.is_dataclass(summary):
            summary = dataclasses.asdict(summary)
        print(json.dumps(strict_json(summary), default=str, allow_nan=False))


def fmt_bytes(n: float) -> str:
    return f"{n:.0f} B" if n < 1024 else f"{n / 1024:.1f} KiB" if n < 1024**2 else f"{n / 1024**2:.2f} MiB"


def results_table(rows: list[dict]) -> list[str]:
    out = [f"{'method':<18}{'dims':>5}{'B/obj':>9}{'file B/obj':>12}{'APE [m]':>16}{'success':>9}{'R@1':>7}"]
    for r in rows:
        out.append(f"{r['method']:<18}{r['dims']:>5}{r['bytes_per_object']:>9.1f}{r['file_bytes_per_object']:>12.1f}"
                   f"{r['ape_rmse_m']:>9.3f} ± {r['ape_std_m']:<5.3f}{r['success_rate']:>8.2f}{r['recall_at_1']:>8.3f}")
    return out
