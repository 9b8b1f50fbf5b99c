"""Which target and settings ssr2 trains with, chosen on validation scenes (never on the scenes a result is
reported on). Each scene is mapped with its single views kept (the default `keep_views`), its query traversal
perceived; every variant is fitted on the map (and its views) and retrieves the queries against the map stored
at 8 bits. R@1 of the query detections, per scene and mean, at each size; `pca-image+llmzip` and `ssr` beside.

    python benchmarks/ssr2_study.py --scenes /tmp/bx/val100/dataset /tmp/bx/val101/dataset --work /tmp/s2w \
        --out docs/ssr2/validation

WORK caches each scene's map and perceived queries; rerunning with the same WORK skips that work.
"""

from __future__ import annotations

import argparse
import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ssrloc.compression import fit, load_text_embedder
from ssrloc.compression.ssr2 import SSR2Config
from ssrloc.experiments.codecs import (RetrievalSet, association_softmax, codec_matches, codec_retrieval, retrieval_set,
                                       true_logp)
from ssrloc.experiments.compress import map_views
from ssrloc.experiments.make_map import map_dataset
from ssrloc.mapping import ObjectMap

DIMS = (4, 8, 16, 32)
BASE = SSR2Config()
VARIANTS = {
    "views (default: share 0.5)": BASE,
    "views, share learned": replace(BASE, share_lr=0.05),
    "views, no leave-one-out": replace(BASE, leave_one_out=False, share_lr=0.05),
    "fused teacher KL": replace(BASE, target="fused", share_lr=0.05),
    "views + fused": replace(BASE, target="both", share_lr=0.05),
    "views, tau 0.05": replace(BASE, tau=0.05, share_lr=0.05),
    "views, 100 epochs": replace(BASE, epochs=100, share_lr=0.05),
    "views, noise 1.0, share learned": replace(BASE, noise=1.0, share_lr=0.05),
    "views, noise 1.0": replace(BASE, noise=1.0),
    "views, noise 0.5": replace(BASE, noise=0.5),
    "views, tau 0.2": replace(BASE, tau=0.2),
    "views, tau 0.3": replace(BASE, tau=0.3),
    "views, tau 0.5": replace(BASE, tau=0.5),
    "views, tau 0.7": replace(BASE, tau=0.7),
    "views, tau 1.0": replace(BASE, tau=1.0),
}


def codec_logp(codec, rs: RetrievalSet, c: int, spread: float) -> float:
    """Mean log-probability of the true object (floored at log 1e-4) of rs's queries under the filter's association
    softmax over the map stored with `codec` at c dims, at τ = spread × the std of the map's match similarities
    (mcl.filter.association_temperature)."""
    from ssrloc.mcl.filter import association_temperature

    q, mapm = codec_matches(codec, rs, c)
    return true_logp(*association_softmax(q, rs.query_gt, mapm, rs.map_gt, association_temperature(mapm, 0.05, spread)))


def scene(dataset: Path, work: Path, embedder) -> tuple[ObjectMap, RetrievalSet]:
    name = dataset.parent.name if dataset.name == "dataset" else dataset.name
    mdir, qpath = work / f"{name}-map", work / f"{name}-queries.npz"
    if not (mdir / "objects.json").is_file():
        map_dataset(dataset=dataset, out=mdir, overwrite=True)
    if not qpath.is_file():
        retrieval_set(dataset, mdir, embedder).save(qpath)
    return ObjectMap.load(mdir), RetrievalSet.load(qpath)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", type=Path, required=True, help="validation datasets")
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True, help="writes OUT.csv and OUT.md")
    ap.add_argument("--bits", type=int, default=8)
    ap.add_argument("--variants", default=None, help="ssr2 variants to fit, '|'-separated names (default: all)")
    ap.add_argument("--spread", default=None,
                    help="also the queries' mean log-probability of the true object at these association spreads "
                         "(comma-separated)")
    args = ap.parse_args()
    spreads = [float(x) for x in args.spread.split(",")] if args.spread else []
    args.work.mkdir(parents=True, exist_ok=True)
    embedder = load_text_embedder()
    scenes = [scene(d, args.work, embedder) for d in tqdm(args.scenes, desc="scenes")]
    rows = []
    chosen = VARIANTS if args.variants is None else {k: VARIANTS[k] for k in args.variants.split("|")}
    runs = [("pca-image+llmzip", None), ("ssr", None)] + [("ssr2", v) for v in chosen]
    for method, variant in tqdm(runs, desc="variants"):
        r1 = []
        for omap, rs in scenes:
            views = map_views(omap, embedder) if variant else None
            codec = fit(method, rs.map_features, rs.map_text, DIMS, args.bits, views=views,
                        ssr2_cfg=VARIANTS[variant] if variant else None)
            r1.append([codec_retrieval(codec, rs, c)["recall_at_1"] for c in DIMS]
                      + [codec_logp(codec, rs, c, sp) for sp in spreads for c in DIMS])
        r1 = np.array(r1)
        for s, (_, rs) in enumerate(scenes):
            rows.append([method, variant or "-", rs.name, *[round(float(x), 4) for x in r1[s]]])
        rows.append([method, variant or "-", "mean", *[round(float(x), 4) for x in r1.mean(0)]])
    header = ["method", "variant", "scene", *[f"r1_{c}" for c in DIMS],
              *[f"logp_{c}@{sp}" for sp in spreads for c in DIMS]]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out.with_suffix(".csv"), "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    lines = ["# ssr2: target and settings on validation scenes", "",
             f"Scenes: {', '.join(rs.name for _, rs in scenes)}; {args.bits}-bit vectors; R@1 of the query traversal's "
             "detections against the map. `python benchmarks/ssr2_study.py` (module docstring).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(v) for v in r) + " |" for r in rows if r[2] == "mean"]
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
