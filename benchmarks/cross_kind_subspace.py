"""Why one projection serves two kinds badly: the share of each kind's object-feature variance that the top-c
principal directions capture, fitted on that kind alone against fitted on the kinds pooled (the start a
cross-kind ssr2 or PCA codec takes) and on the kind-conditioned basis `train-codec --per-kind` starts from
(`ssr2.kind_start`: each kind about its own mean, scaled to unit variance). A kind whose share drops on the pooled
basis has lost dimensions to the other kind's directions (and to the direction between the kinds' means) before
any training.

    python benchmarks/cross_kind_subspace.py --corpus rooms=/tmp/fleet/replica-{200,210} streets=/tmp/fleet/kitti-200
"""

from __future__ import annotations

import argparse

import numpy as np

from ssrloc.compression.pca import pca
from ssrloc.compression.ssr2 import kind_start
from ssrloc.experiments.codecs import expand_maps
from ssrloc.mapping import ObjectMap

DIMS = (4, 8, 16, 32)


def captured(x: np.ndarray, comps: np.ndarray) -> float:
    """Share of x's variance (about its own mean) in the span of the orthonormal rows of comps."""
    xc = x - x.mean(0)
    return float(((xc @ comps.T) ** 2).sum() / (xc**2).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", nargs="+", required=True, metavar="KIND=FOLDER",
                    help="a kind's label and a corpus folder (repeat a label to pool several folders)")
    args = ap.parse_args()
    folders: dict[str, list[str]] = {}
    for spec in args.corpus:
        label, sep, path = spec.partition("=")
        if not sep or not label or not path:
            ap.error(f"--corpus wants KIND=FOLDER, got {spec!r}")
        folders.setdefault(label, []).append(path)
    if len(folders) < 2:
        ap.error("--corpus needs at least two kinds")
    feats = {k: np.concatenate([ObjectMap.load(p).features for p in expand_maps(v)]) for k, v in folders.items()}
    pooled = np.concatenate(list(feats.values()))
    labels = np.concatenate([np.full(len(x), i) for i, x in enumerate(feats.values())])
    conditioned = {c: kind_start(pooled, labels, c)[0].astype(np.float64) for c in DIMS}
    print("objects: " + ", ".join(f"{k} {len(x)}" for k, x in feats.items()))
    print("| kind | basis | " + " | ".join(f"{c} dims" for c in DIMS) + " |")
    print("|---|---|" + "---:|" * len(DIMS))
    for k, x in feats.items():
        own = [captured(x, pca(x, c)[1].astype(np.float64)) for c in DIMS]
        shared = [captured(x, pca(pooled, c)[1].astype(np.float64)) for c in DIMS]
        print(f"| {k} | its own | " + " | ".join(f"{v:.3f}" for v in own) + " |")
        print(f"| {k} | pooled | " + " | ".join(f"{v:.3f}" for v in shared) + " |")
        print(f"| {k} | kind-conditioned | " + " | ".join(f"{captured(x, conditioned[c]):.3f}" for c in DIMS) + " |")


if __name__ == "__main__":
    main()
