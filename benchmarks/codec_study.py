"""Shared-codec studies on a training corpus: SSR's hyperparameter sensitivity (validation scenes), the
data-efficiency study (SSR vs AE on 25 / 50 / 75 / 100 % of the training objects, test scenes) and SSR-FL
against centralized training (test scenes). Retrieval: each query observation of a scene's query
traversal against that scene's map, stored with the codec (quantized, decoded); relevant = the same
ground-truth instance. R@1 and mAP@5, mean over scenes. Training never sees a validation or test scene.

    ssrloc corpus --kind replica --seeds 200..219 --out CORPUS
    python benchmarks/codec_study.py --corpus CORPUS --work WORK --out docs/codec_study

WORK caches the validation / test scenes (seeds --val, --test), their perceived queries and their LLMZip
caption sizes; rerunning with the same WORK skips that work.
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ssrloc.compression import SSRConfig, fit, load_text_codec, load_text_embedder
from ssrloc.compression.quantize import vector_bytes
from ssrloc.experiments.codecs import (RetrievalSet, codec_retrieval, expand_maps, load_training_maps, make_corpus,
                                       retrieval_set, train_codec)
from ssrloc.experiments.federated import train_codec_federated
from ssrloc.compression import read_codec

DIMS = (4, 8, 16, 32)
BITS = 8


def eval_sets(kind: str, seeds: list[int], work: Path, embedder) -> list[RetrievalSet]:
    out = []
    for seed in seeds:
        cache = work / "sets" / f"{kind}-{seed}.npz"
        if not cache.is_file():
            corpus = work / f"{kind}-{seed}"
            if not (corpus / "corpus.json").is_file():
                make_corpus(kind=kind, seeds=[seed], out=corpus, overwrite=True)
            cache.parent.mkdir(parents=True, exist_ok=True)
            retrieval_set(corpus / f"{kind}-{seed}" / "dataset", corpus / f"{kind}-{seed}" / "map", embedder).save(cache)
        out.append(RetrievalSet.load(cache))
    return out


def caption_bytes(sets: list[RetrievalSet], work: Path) -> float:
    """Mean LLMZip bytes per caption (with its checksum) over the sets' map objects."""
    cache = work / "caption_bytes.json"
    names = [s.name for s in sets]
    if cache.is_file() and json.loads(cache.read_text())["sets"] == names:
        return json.loads(cache.read_text())["mean"]
    codec = load_text_codec("llmzip")
    sizes = [len(b) for s in sets for b in codec.encode_many(s.captions)]
    cache.write_text(json.dumps({"sets": names, "mean": float(np.mean(sizes)), "captions": len(sizes)}))
    return float(np.mean(sizes))


def score(codec, sets: list[RetrievalSet], dims) -> dict[int, tuple[float, float]]:
    """dims -> (mean R@1, mean mAP@5) over the sets."""
    out = {}
    for c in dims:
        r = [codec_retrieval(codec, s, c) for s in sets]
        out[c] = (float(np.mean([x["recall_at_1"] for x in r])), float(np.mean([x["map_at_5"] for x in r])))
    return out


def write_table(path: Path, header: list[str], rows: list[list], title: str, notes: list[str]) -> None:
    with open(path.with_suffix(".csv"), "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    fmt = [f"{v:.3f}" if isinstance(v, float) else str(v) for r in rows for v in r]
    w = len(header)
    lines = [f"# {title}", "", *notes, "", "| " + " | ".join(header) + " |", "|" + "---|" * w]
    lines += ["| " + " | ".join(fmt[i * w:(i + 1) * w]) + " |" for i in range(len(rows))]
    path.with_suffix(".md").write_text("\n".join(lines) + "\n")


def sensitivity(train, val, out: Path, command: str) -> None:
    feats, text = train
    base = SSRConfig()
    configs = [("tau", t, replace(base, tau_teacher=t, tau_student=t)) for t in (0.02, 0.05, 0.1, 0.5, 1.0)]
    configs += [("text weight", w, replace(base, text_weight=w)) for w in (0.0, 0.25, 0.75)]
    configs += [("KL direction", "reverse (paper)", replace(base, kl="reverse")),
                ("KL direction", "reverse, tau 0.5", replace(base, kl="reverse", tau_teacher=0.5, tau_student=0.5))]
    rows = []
    for what, value, cfg in tqdm(configs, desc="sensitivity"):
        t0 = time.perf_counter()
        s = score(fit("ssr", feats, text, DIMS, BITS, ssr_cfg=cfg), val, (8, 32))
        rows.append(["ssr", what, value, cfg.tau_teacher, cfg.text_weight, cfg.kl, s[8][0], s[8][1], s[32][0], s[32][1],
                     round(time.perf_counter() - t0, 1)])
    for m in ("pca-image+llmzip", "pca-image"):  # fixed baselines, no hyperparameters
        s = score(fit(m, feats, text, DIMS, BITS), val, (8, 32))
        rows.append([m, "baseline", "-", "-", 0.5 if "llmzip" in m else 0.0, "-", s[8][0], s[8][1], s[32][0], s[32][1], 0.0])
    write_table(out / "sensitivity", ["method", "varied", "value", "tau", "text weight", "KL", "R@1 8d", "mAP@5 8d",
                                      "R@1 32d", "mAP@5 32d", "train s"], rows,
                "SSR sensitivity: temperature, text weight, KL direction (validation scenes)",
                [f"Command: `{command}`", "",
                 f"Shared codecs fitted on the corpus ({len(feats)} objects), {BITS}-bit vectors; retrieval on the "
                 f"validation scenes ({', '.join(s.name for s in val)}), mean over them. Defaults (SSRConfig): tau 0.05, "
                 "text weight 0.5, forward KL(teacher || student); one setting is varied per row."])


def data_efficiency(train, test, cap_b: float, out: Path, command: str, seed: int = 0) -> list[list]:
    feats, text = train
    order = np.random.default_rng(seed).permutation(len(feats))
    ae_match = int(round(8 + cap_b))  # AE dims whose payload equals SSR-8's vector + caption
    rows = []
    for frac in tqdm((0.25, 0.5, 0.75, 1.0), desc="data efficiency"):
        sel = np.sort(order[:int(round(frac * len(feats)))])
        f, t = feats[sel], text[sel]
        for name, method, dims, at, payload in (
                ("ssr 8 (+caption)", "ssr", DIMS, 8, vector_bytes(8, BITS) + cap_b),
                ("pca-image+llmzip 8 (+caption)", "pca-image+llmzip", DIMS, 8, vector_bytes(8, BITS) + cap_b),
                ("ae-image 8", "ae-image", (8,), 8, vector_bytes(8, BITS)),
                (f"ae-image {ae_match}", "ae-image", (ae_match,), ae_match, vector_bytes(ae_match, BITS))):
            s = score(fit(method, f, t, dims, BITS, seed=seed), test, (at,))[at]
            rows.append([name, frac, len(sel), round(payload, 2), s[0], s[1]])
    write_table(out / "data_efficiency", ["method", "fraction", "training objects", "payload B/object", "R@1", "mAP@5"],
                rows, "Data efficiency: SSR vs AE on 25-100 % of the training objects (test scenes)",
                [f"Command: `{command}`", "",
                 f"Training objects: a seeded random subset (seed {seed}) of the corpus ({len(feats)} objects). "
                 f"Retrieval on the test scenes ({', '.join(s.name for s in test)}), never trained on. SSR stores 8 "
                 f"dims at {BITS} bits plus the LLMZip caption ({cap_b:.1f} B/object measured on these maps); AE at 8 dims "
                 f"has the same vector bytes, AE at {ae_match} dims the same payload."])
    _plot_efficiency(rows, out / "data_efficiency.png")
    return rows


def _plot_efficiency(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for k, (ax, label) in enumerate(zip(axes, ("R@1", "mAP@5"))):
        for name in dict.fromkeys(r[0] for r in rows):
            rr = [r for r in rows if r[0] == name]
            ax.plot([100 * r[1] for r in rr], [r[4 + k] for r in rr], marker="o", label=f"{name} ({rr[0][3]:.0f} B)")
        ax.set_xlabel("training objects used (%)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Data efficiency on unseen scenes", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def federated(corpus: Path, test, out: Path, command: str, nodes: int, seeds: list[int]) -> None:
    """Centralized vs SSR-FL, each trained once per seed in `seeds` (initialisation and batch order): the
    seed-to-seed spread of centralized training is the noise the difference is read against."""
    rc, rf, t_c, t_f = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in tqdm(seeds, desc="SSR-FL vs centralized"):
            t0 = time.perf_counter()
            c = train_codec(maps=[corpus], method="ssr", dims=list(DIMS), bits=BITS, seed=seed,
                            out=Path(tmp) / f"central{seed}.ssrc")
            t_c.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            f = train_codec_federated(maps=[corpus], world_size=nodes, dims=list(DIMS), bits=BITS, seed=seed,
                                      out=Path(tmp) / f"fl{seed}.ssrc")
            t_f.append(time.perf_counter() - t0)
            rc.append(score(read_codec(Path(c.out)).codec, test, DIMS))
            rf.append(score(read_codec(Path(f.out)).codec, test, DIMS))
            prov = read_codec(Path(f.out)).header["provenance"]
    rows = []
    for d in DIMS:
        a, b = np.array([r[d][0] for r in rc]), np.array([r[d][0] for r in rf])
        rows.append([d, round(a.mean(), 4), round(b.mean(), 4), round((b - a).mean(), 4),
                     round(float(np.abs(b - a).max()), 4), round(float(a.std(ddof=1)) if len(a) > 1 else float("nan"), 4),
                     round(float(np.mean([r[d][1] for r in rc])), 4), round(float(np.mean([r[d][1] for r in rf])), 4)])
    write_table(out / "federated", ["dims", "R@1 centralized", f"R@1 SSR-FL ({nodes} nodes)", "mean delta R@1",
                                    "max |delta| (one seed)", "std R@1 centralized over seeds",
                                    "mAP@5 centralized", "mAP@5 SSR-FL"], rows,
                f"SSR-FL ({nodes} processes, gloo) vs centralized training on the same corpus (test scenes)",
                [f"Command: `{command}`", "",
                 f"Same corpus ({c.objects} objects, {c.maps} maps), same hyperparameters and epochs; SSR-FL: maps "
                 f"round-robin over {nodes} nodes (objects per node {prov['node_objects']}), FedAvg after every epoch. "
                 f"Each trained once per seed {seeds} (initialisation, batch order); R@1 and mAP@5 are means over the "
                 "seeds, delta = SSR-FL − centralized of the same seed; the centralized std over seeds is the "
                 f"training noise. Wall time per training: centralized {np.mean(t_c):.0f} s, SSR-FL {np.mean(t_f):.0f} s "
                 "(one 2-core machine)."])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", required=True, help="training corpus (ssrloc corpus)")
    ap.add_argument("--kind", default="replica")
    ap.add_argument("--val", default="100,101", help="validation scene seeds (hyperparameters)")
    ap.add_argument("--test", default="0,1,2", help="test scene seeds (reported)")
    ap.add_argument("--work", required=True, help="cache folder for the evaluation scenes")
    ap.add_argument("--out", required=True)
    ap.add_argument("--studies", default="sensitivity,data-efficiency,federated")
    ap.add_argument("--nodes", type=int, default=4)
    ap.add_argument("--fl-seeds", default="0,1,2", help="training seeds of the SSR-FL vs centralized comparison")
    args = ap.parse_args()
    command = "python benchmarks/codec_study.py --corpus CORPUS --work WORK --out docs/codec_study" + (
        f" --studies {args.studies}" if args.studies != ap.get_default("studies") else "")
    work, out = Path(args.work), Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    val_seeds, test_seeds = [int(s) for s in args.val.split(",")], [int(s) for s in args.test.split(",")]
    omaps = load_training_maps(expand_maps([Path(args.corpus)]))
    train_seeds = {int(o.scene["seed"]) for o in omaps if o.scene}
    if train_seeds & set(val_seeds + test_seeds):
        raise SystemExit(f"the corpus holds evaluation seeds {sorted(train_seeds & set(val_seeds + test_seeds))}")
    embedder = load_text_embedder()
    train = (np.concatenate([o.features for o in omaps]), embedder.embed([c for o in omaps for c in o.captions]))
    studies = args.studies.split(",")
    if "sensitivity" in studies:
        sensitivity(train, eval_sets(args.kind, val_seeds, work, embedder), out, command)
    test = eval_sets(args.kind, test_seeds, work, embedder) if {"data-efficiency", "federated"} & set(studies) else []
    if "data-efficiency" in studies:
        data_efficiency(train, test, caption_bytes(test, work), out, command)
    if "federated" in studies:
        federated(Path(args.corpus), test, out, command, args.nodes, [int(x) for x in args.fl_seeds.split(",")])
    for f in sorted(out.glob("*.md")):
        print(f.read_text())


if __name__ == "__main__":
    main()
