"""A fleet codec for ssr2: trained once on a corpus of training scenes (their maps' single views), used unchanged on
unseen scenes, against ssr2 fitted on each map, the shared `ssr` codec trained on the same corpus and
`pca-image+llmzip` fitted on each map; optionally ssr2 trained by SSR-FL on the same corpus (`--federated N`
nodes) and further shared codecs given as files (`--codec LABEL=FILE.ssrc`, e.g. a cross-kind codec). Retrieval
of each test scene's query detections against its map stored at 8 bits; R@1 per size, and paired differences (the
same queries) with a 95 % CI by bootstrap over scenes (`ssrloc.experiments.paired.compare`). File bytes per object
beside: a shared codec's container holds no weights.

    ssrloc corpus --kind replica --seeds 200..249 --out CORPUS
    python benchmarks/ssr2_fleet.py --corpus CORPUS --scenes /tmp/motion/replica-walk-{3,4,5,6}/dataset \
        --work /tmp/s2w --out docs/ssr2/fleet [--federated 4] [--epochs 60] [--codec cross=cross.ssrc]

WORK caches each test scene's map (views kept) and perceived queries, its per-map fits, and the trained codecs under a
key of their corpus and epochs (delete a codec file to retrain it).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import sys
from pathlib import Path

# as the CLI: OpenMP threads that spin while they wait collapse beside other jobs (the ssr2 fit on 50 streets ran
# 36 s an epoch beside two corpus jobs with libgomp's default), so torch's waits are passive; set before it loads
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))
from ssr2_study import scene  # noqa: E402  (the same cached maps and queries)

from ssrloc.compression import SSR2Config, codec_to_bytes, fit, load_text_embedder, read_codec  # noqa: E402
from ssrloc.experiments.codecs import codec_retrieval, train_codec  # noqa: E402
from ssrloc.experiments.federated import train_codec_federated  # noqa: E402
from ssrloc.experiments.compress import compress_map, map_views  # noqa: E402
from ssrloc.experiments.paired import compare  # noqa: E402

DIMS = (4, 8, 16, 32)
_BARS: dict = {}


def _bar(label: str, i: int, n: int) -> None:
    """A tqdm bar per training stage (train_codec's progress callback)."""
    bar = _BARS.get(label) or _BARS.setdefault(label, tqdm(total=n, desc=label))
    bar.update(i - bar.n)
    if i >= n:
        bar.close()


def _per_map(method: str, omap, rs, embedder, work: Path):
    """`method` fitted on the test map itself (ssr2 on its own views), cached in WORK as an .ssrc file."""
    path = work / f"{rs.name}-per-map-{method}.ssrc"
    if path.is_file():
        return read_codec(path).codec
    codec = fit(method, rs.map_features, rs.map_text, DIMS, 8, views=map_views(omap, embedder) if method == "ssr2" else None)
    path.write_bytes(codec_to_bytes(codec, feature_backend=omap.feature_backend, text_model=embedder.fingerprint,
                                    provenance={"map": rs.name}))
    return codec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", type=Path, nargs="+", required=True, help="training corpora (ssrloc corpus)")
    ap.add_argument("--scenes", nargs="+", type=Path, required=True, help="unseen test datasets")
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True, help="writes OUT.csv, OUT.md, OUT.json")
    ap.add_argument("--epochs", type=int, default=None, help="ssr2's epochs (default: its validated 300)")
    ap.add_argument("--federated", type=int, default=0, metavar="N", help="also train ssr2 by SSR-FL on N nodes")
    ap.add_argument("--codec", action="append", default=[], metavar="LABEL=FILE",
                    help="a further shared ssr2 codec to test (compared with the corpus's own)")
    ap.add_argument("--skip-ssr2-per-map", action="store_true",
                    help="no per-map ssr2 fits (a rerun that only adds --codec rows; per-map fits are cached otherwise)")
    ap.add_argument("--skip-ssr-shared", action="store_true",
                    help="no shared `ssr` codec (a study of ssr2 codecs only: its training is the corpus's costliest)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    cfg = SSR2Config(epochs=args.epochs) if args.epochs else None
    # a cached codec is reused only for the corpus and settings it was trained on: its file name carries their key
    key = hashlib.sha256(json.dumps([sorted(str(c.resolve()) for c in args.corpus), args.epochs]).encode()).hexdigest()[:12]
    shared = {}
    for method in ("ssr2",) if args.skip_ssr_shared else ("ssr2", "ssr"):
        path = args.work / f"fleet-{method}-{key}.ssrc"
        if not path.is_file():
            train_codec(maps=args.corpus, method=method, dims=list(DIMS), bits=8, out=path, overwrite=True,
                        ssr2_cfg=cfg if method == "ssr2" else None, progress=_bar)
        shared[f"{method} shared"] = read_codec(path)
    if args.federated:
        path = args.work / f"fleet-ssr2-fl{args.federated}-{key}.ssrc"
        if not path.is_file():
            train_codec_federated(maps=args.corpus, world_size=args.federated, method="ssr2", dims=list(DIMS), bits=8,
                                  out=path, ssr2_cfg=cfg, overwrite=True, timeout_s=3600.0, progress=_bar)
        shared[f"ssr2 SSR-FL {args.federated}"] = read_codec(path)
    for spec in args.codec:
        label, _, path = spec.partition("=")
        shared[f"ssr2 {label}"] = read_codec(Path(path))
    embedder = load_text_embedder()
    scenes = [scene(d, args.work, embedder) for d in tqdm(args.scenes, desc="test scenes")]
    rows, units, file_bytes = [], {}, {}
    for omap, rs in tqdm(scenes, desc="codecs"):
        fitted = ("pca-image+llmzip",) if args.skip_ssr2_per_map else ("ssr2", "pca-image+llmzip")
        per_map = {m: _per_map(m, omap, rs, embedder, args.work) for m in fitted}
        codecs = {**({"ssr2 per-map": per_map["ssr2"]} if "ssr2" in per_map else {}),
                  **{k: v.codec for k, v in shared.items()}, "pca-image+llmzip per-map": per_map["pca-image+llmzip"]}
        for name, codec in codecs.items():
            for c in DIMS:
                units.setdefault((name, c), {})[rs.name] = codec_retrieval(codec, rs, c)["hits"]
        cache = args.work / f"{rs.name}-file-bytes.json"  # per codec identity: file bytes per object less the caption
        known = json.loads(cache.read_text()) if cache.is_file() else {}
        for name, kw, ident in ((("ssr2 per-map", {"method": "ssr2", "dims": list(DIMS)}, "per-map"),) * ("ssr2" in per_map) +
                                tuple((k, {"codec": v}, v.identity) for k, v in shared.items() if k.startswith("ssr2 "))):
            if ident not in known:
                _, s = compress_map(object_map=omap, text_codec="raw", **kw)
                known[ident] = s.file_bytes_per_object - s.caption_bytes
            file_bytes.setdefault(name, []).append(known[ident])
        cache.write_text(json.dumps(known))
    names = list(codecs)
    for name in names:
        for c in DIMS:
            per_scene = [float(np.nanmean(h)) for h in units[(name, c)].values()]
            rows.append([name, c, round(float(np.mean(per_scene)), 4), len(per_scene)])
    pairs = []
    others = [k for k in shared if k.startswith("ssr2 ") and k != "ssr2 shared"]
    for a, b in (("ssr2 shared", "ssr2 per-map"), ("ssr2 shared", "ssr shared"), ("ssr2 shared", "pca-image+llmzip per-map"),
                 ("ssr2 per-map", "pca-image+llmzip per-map"), *((k, "ssr2 shared") for k in others),
                 *((k, "ssr2 per-map") for k in others), *((k, "pca-image+llmzip per-map") for k in others),
                 *((x, y) for i, x in enumerate(others) for y in others[i + 1:])):
        if a not in names or b not in names:
            continue
        for c in DIMS:
            p = compare(units[(a, c)], units[(b, c)], a_name=a, b_name=b, mode="retrieval", metric="recall_at_1")
            pairs.append(p.to_json() | {"dims": c})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out.with_suffix(".csv"), "w", newline="") as f:
        csv.writer(f).writerows([["codec", "dims", "recall_at_1", "scenes"], *rows])
    prov = {m: shared[m].header.get("provenance", {}) for m in shared}
    train = [f"{m}: {p.get('objects', '?')} objects, {p.get('views', '-')} views, {p.get('training', '?')}, "
             f"{p.get('train_s', '?')} s" + (f", epoch {p['epoch']} kept (held-out R@1 {p.get('held_r1_start')} -> "
                                               f"{p.get('held_r1')})" if "epoch" in p else "") for m, p in prov.items()]
    args.out.with_suffix(".json").write_text(json.dumps({"rows": rows, "paired": pairs, "provenance": prov,
                                                         "file_bytes_per_object_less_caption": {
                                                             k: float(np.mean(v)) for k, v in file_bytes.items()}},
                                                        indent=1) + "\n")
    lines = ["# ssr2: a fleet codec against per-map fits", "",
             f"Corpus: {', '.join(map(str, args.corpus))}; test scenes: {', '.join(rs.name for _, rs in scenes)}; 8-bit; "
             "R@1 of the query detections.", "", "Codecs: " + "; ".join(train) + ".", "",
             "| codec | " + " | ".join(f"R@1 {c}" for c in DIMS) + " |", "|---|" + "---:|" * len(DIMS)]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(f"{r[2]:.3f}" for r in rows if r[0] == name) + " |")
    lines += ["", "Paired (A − B, the same queries; 95 % CI by bootstrap over scenes):", "",
              "| A | B | dims | A − B | 95 % CI | verdict |", "|---|---|---:|---:|---|---|"]
    lines += [f"| {p['a']} | {p['b']} | {p['dims']} | {p['delta']:+.4f} | [{p['ci95_low']:+.4f}, {p['ci95_high']:+.4f}] | "
              f"{p['verdict']} |" for p in pairs]
    lines += ["", "File bytes per object without the caption (vector + record; the per-map container carries its "
              "weights): " + ", ".join(f"{k} {np.mean(v):.1f}" for k, v in file_bytes.items())]
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
