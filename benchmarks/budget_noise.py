"""Choose the budget allocator's observation noise (compression/budget.py, `ObservationNoise`) on validation
rooms: R@1 of the query traversal's detections against maps compressed under byte budgets, for a grid of
(σ_image, σ_text). Validation scenes only (the reported scenes never choose a setting).

    python benchmarks/budget_noise.py --scenes /tmp/val100 /tmp/val101 --budgets 16,24 \
        --grid 0:0,0.5:0.5,1:1,2:2,1:2,2:1 --method pca-image+llmzip
    python benchmarks/budget_noise.py --scenes /tmp/val100 /tmp/val101 --budgets 8,16,24 --grid 0:0 \
        --proxies richest:1,uniform:1,uniform:3
    python benchmarks/budget_noise.py --scenes ROOM200 ROOM201 --budgets 8,16,24 --grid 0:0 \
        --proxies richest:1:fused:p,richest:1:views:logp,richest:1:views:p,richest:1:fused:logp

Each SCENE folder holds `dataset/` (ssrloc scene) and `map/` (ssrloc map). Prints one line per (σ, budget) with
the mean R@1 over scenes, the uniform rows beside them, and the best setting.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ssrloc.compression import from_bytes, load_text_embedder, retrieval_metrics
from ssrloc.compression.budget import ObservationNoise
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.localize import CaptionCache, decode_map, open_query, perceive_query
from ssrloc.mapping import ObjectMap


def queries(root: Path, embedder):
    ds, seq, prof = open_query(root / "dataset", None)
    seen = [o for o in perceive_query(ds, seq, prof, embedder=embedder).observations if len(o)]
    return (np.concatenate([o.features for o in seen]), np.concatenate([o.caption_emb for o in seen]),
            np.concatenate([o.gt_ids for o in seen]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", required=True, type=Path)
    ap.add_argument("--budgets", default="16,24")
    ap.add_argument("--grid", default="0:0,0.5:0.5,1:1,2:2,1:2,2:1", help="σ_image:σ_text pairs")
    ap.add_argument("--method", default="pca-image+llmzip")
    ap.add_argument("--dims", default="4,8,16,32")
    ap.add_argument("--proxies", default="uniform:3",
                    help="allocators to compare, PROXY:ROUNDS[:OBSERVE[:VALUE]] (uniform: each option valued as a "
                         "uniform map at it; richest: the others at their richest option; richest:1 is the first "
                         "budgets' allocator; OBSERVE fused (default) or views; VALUE p (default) or logp)")
    args = ap.parse_args()
    budgets = [float(b) for b in args.budgets.split(",")]
    grid = [tuple(float(v) for v in g.split(":")) for g in args.grid.split(",")]
    dims = [int(d) for d in args.dims.split(",")]
    rounds_list = [tuple((p.split(":") + ["fused", "p"])[:4]) for p in args.proxies.split(",")]
    rounds_list = [(pr, int(r), ob, va) for pr, r, ob, va in rounds_list]
    embedder = load_text_embedder()
    cache = CaptionCache()
    r1: dict = {}
    for root in args.scenes:
        omap = ObjectMap.load(root / "map")
        qf, qe, qg = queries(root, embedder)
        gt = np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects])

        def recall(dec):
            return retrieval_metrics(dec.query(qf, qe), qg, dec.match, gt, k=5)["recall_at_1"]

        data, _ = compress_map(object_map=omap, method=args.method, dims=dims, caption_cache=cache)
        for c in dims:
            dec = decode_map(from_bytes(data), c, cache=cache)
            r1.setdefault(("uniform", c), []).append((dec.bytes.payload_bytes, recall(dec)))
        for si, st in grid:
            for b in budgets:
                for proxy, rounds, observe, value in rounds_list:
                    data, s = compress_map(object_map=omap, method=args.method, dims=dims, caption_cache=cache, budget=b,
                                           budget_noise=ObservationNoise(si, st), budget_rounds=rounds,
                                           budget_proxy=proxy, budget_observe=observe, budget_value=value)
                    key = ((si, st), b) if len(rounds_list) == 1 else ((si, st, proxy, rounds, observe, value), b)
                    r1.setdefault(key, []).append((s.payload_bytes_per_object, recall(decode_map(from_bytes(data),
                                                                                                 cache=cache))))
                    print(f"  {root.name} σ={si}:{st} {proxy}:{rounds}:{observe}:{value} budget {b:g}: R@1 {r1[key][-1][1]:.4f} "
                          f"{s.allocation}", flush=True)
    print(f"\n{args.method}, mean over {len(args.scenes)} validation scenes:")
    for key, v in r1.items():
        bytes_, rec = np.mean(v, 0)
        print(f"  {str(key[0]):>10}  {key[1]!s:>4}  {bytes_:6.1f} B/object  R@1 {rec:.4f}")
    if len(rounds_list) == 1:
        best = max(grid, key=lambda g: np.mean([np.mean([x[1] for x in r1[(g, b)]]) for b in budgets]))
        print(f"best σ_image:σ_text over budgets {budgets}: {best[0]}:{best[1]}")


if __name__ == "__main__":
    main()
