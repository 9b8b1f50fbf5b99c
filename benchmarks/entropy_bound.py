"""How much can entropy coding save on 8-bit vector levels at all? The empirical entropy of each dimension's
quantized levels on the map itself — a factorized prior fitted to the very data it codes, its own cost ignored:
a bound no per-dimension prior stored with the codec can beat — beside the container's entropy-coded bytes.

    python benchmarks/entropy_bound.py MAP [MAP ...] [--method pca-image] [--dims 4,8,16,32]

MAP: an `ssrloc map` folder. Prints, per map and size, the plug-in entropy in bits per dimension (biased low for
few objects: it never exceeds log2 of the object count), the Miller–Madow-corrected one, the savings they allow
against 8 fixed bits, and the saving the codec's arithmetic code realises on the same map (`--fixed-length` vs
the default code, vector bytes only).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ssrloc.compression import fit
from ssrloc.compression.quantize import vector_bytes
from ssrloc.mapping import ObjectMap


def entropy_bits(levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column of (N, D) integer levels: (plug-in entropy, Miller–Madow-corrected entropy) in bits."""
    n = len(levels)
    plug, mm = [], []
    for d in range(levels.shape[1]):
        _, c = np.unique(levels[:, d], return_counts=True)
        p = c / n
        h = float(-(p * np.log2(p)).sum())
        plug.append(h)
        mm.append(h + (len(c) - 1) / (2 * n * np.log(2)))
    return np.array(plug), np.array(mm)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("maps", nargs="+", type=Path)
    ap.add_argument("--method", default="pca-image")
    ap.add_argument("--dims", default="4,8,16,32")
    args = ap.parse_args()
    dims = [int(d) for d in args.dims.split(",")]
    for root in args.maps:
        omap = ObjectMap.load(root)
        codec = fit(args.method, omap.features, None, dims, 8, seed=0)
        full = codec.encode_vectors(omap.features, None, max(dims))
        levels = codec.decode_levels(full, max(dims))
        plug, mm = entropy_bits(levels)
        for c in dims:
            coded = sum(len(b) for b in codec.encode_levels(levels[:, :c]))
            flat = len(omap) * vector_bytes(c, 8)  # the fixed-length code
            print(f"{root.name} ({len(omap)} objects) {c:>2} dims: plug-in {plug[:c].mean():.2f} bits/dim "
                  f"(saving ≤ {1 - plug[:c].mean() / 8:.1%}), Miller–Madow {mm[:c].mean():.2f} "
                  f"(≤ {1 - mm[:c].mean() / 8:.1%}); the arithmetic code saves {1 - coded / flat:.1%}", flush=True)


if __name__ == "__main__":
    main()
