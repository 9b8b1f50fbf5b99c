"""Rate-quality of the learned image codec (`hyperprior`) beside JPEG and JPEG 2000, on the object crops a map
stores and on whole frames (the VPR element), of scenes the codec was not trained on.

    ssrloc scene --kind replica --seed 0 --out data/replica0
    ssrloc scene --kind kitti --seed 0 --out data/kitti0
    python benchmarks/hyperprior_study.py --scenes data/replica0 data/kitti0 --out docs/hyperprior

Crops are what the mapper stores (`mapping.features.crop`: the box of an object's pixels, padded by 10 %), taken
from the ground-truth instance masks of every `--stride`-th map frame (objects of at least `--min-area` px).
Per codec and level: mean bytes per image, PSNR (of the pooled squared error), and the cosine between the
efficientnet-lite0 feature of the decoded image and of the original (what re-extraction from decoded pixels
keeps). The first run trains the default hyperprior model (cached; minutes); later runs load it.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

import ssrloc.experiments.hyperprior  # noqa: F401  (registers the training images)
from ssrloc.compression import METHODS, fit
from ssrloc.compression import hyperprior as hp
from ssrloc.mapping.features import crop, make_feature_backend
from ssrloc.scenes import load_dataset

LEVELS = {"jpeg": (5, 10, 15, 25, 40, 60, 80), "jp2": (22, 24, 26, 28, 30, 33, 36), "hyperprior": (1, 2, 3, 4, 5, 6)}


def crops_of(dataset: Path, stride: int, min_area: int, limit: int, rng: np.random.Generator):
    seq = load_dataset(dataset).traversal(None, "map")
    crops, frames = [], []
    for i in range(0, len(seq), stride):
        f = seq[i]
        frames.append(f.rgb)
        for oid in np.unique(f.instance_id):
            if oid == 0:
                continue
            rr, cc = np.nonzero(f.instance_id == oid)
            if len(rr) >= min_area:
                crops.append(crop(f.rgb, (rr.min(), cc.min(), rr.max() + 1, cc.max() + 1)))
    pick = rng.choice(len(crops), min(limit, len(crops)), replace=False) if len(crops) > limit else np.arange(len(crops))
    return [crops[k] for k in sorted(pick)], frames[:: max(1, len(frames) // 20)]


def measure(images: list[np.ndarray], method: str, level: int, fb, ref_feat: np.ndarray) -> dict:
    codec = fit(method, np.zeros((1, 4), np.float32), None, [level])
    t0 = time.perf_counter()
    blobs = codec.encode_images(images, level)
    t1 = time.perf_counter()
    dec = codec.decode_images(blobs)
    t2 = time.perf_counter()
    sq = sum(float(np.sum((d.astype(np.float64) - i) ** 2)) for d, i in zip(dec, images))
    mse = sq / sum(i.size for i in images)
    cos = np.sum(fb.embed_crops(dec) * ref_feat, 1)
    est = None
    if method == "hyperprior":  # the model's own rate against the coded bytes (a collapsed or broken model shows)
        model = METHODS[method]._model(codec.params)
        bits = np.array([model.rate_estimate(i, level) for i in images])
        est = (float(bits.sum()) / 8 / len(images), float(bits[:, 1].sum() / bits.sum()))
    return {"method": method, "level": level, "bytes": round(float(np.mean([len(b) for b in blobs])), 1),
            "bpp": round(8 * sum(len(b) for b in blobs) / sum(i.shape[0] * i.shape[1] for i in images), 4),
            "psnr_db": round(10 * np.log10(255 ** 2 / max(mse, 1e-12)), 2), "feature_cos": round(float(np.mean(cos)), 4),
            "encode_ms": round(1000 * (t1 - t0) / len(images), 2), "decode_ms": round(1000 * (t2 - t1) / len(images), 2),
            "model_bytes": "" if est is None else round(est[0], 1), "z_share": "" if est is None else round(est[1], 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--stride", type=int, default=10)
    ap.add_argument("--min-area", type=int, default=600)
    ap.add_argument("--crops", type=int, default=200, help="crops per scene (a random subset, seed 0)")
    ap.add_argument("--replot", action="store_true", help="rewrite results.md and rate_quality.png from "
                    "OUT/results.csv")
    args = ap.parse_args()
    out = Path(args.out)
    if args.replot:
        with open(out / "results.csv") as f:
            rows = [{k: (v if k in ("scene", "images", "method") or v == "" else float(v)) for k, v in r.items()}
                    for r in csv.DictReader(f)]
        _write_md(out, rows, args, hp.model_for(METHODS["hyperprior"].config, train_if_missing=False), 0.0)
        return _plot(out, rows)
    out.mkdir(parents=True, exist_ok=True)
    t_model = time.perf_counter()
    model = hp.model_for(METHODS["hyperprior"].config, progress=None)
    t_model = time.perf_counter() - t_model
    fb = make_feature_backend("efficientnet-lite0")
    rows = []
    runs = []
    for scene in args.scenes:
        crops, frames = crops_of(Path(scene), args.stride, args.min_area, args.crops, np.random.default_rng(0))
        for what, images in (("crop", crops), ("frame", frames)):
            runs.append((Path(scene).name, what, images, fb.embed_crops(images)))
    jobs = [(r, m, q) for r in runs for m, levels in LEVELS.items() for q in levels]
    for (scene, what, images, ref), method, level in tqdm(jobs, desc="codec levels"):
        rows.append({"scene": scene, "images": what, "n": len(images),
                     "mean_px": int(np.mean([i.shape[0] * i.shape[1] for i in images])),
                     **measure(images, method, level, fb, ref)})
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _write_md(out, rows, args, model, t_model)
    _plot(out, rows)
    print((out / "results.md").read_text())


def _write_md(out: Path, rows: list[dict], args, model, t_model: float) -> None:
    cfg = model.cfg
    lines = ["# The learned image codec beside JPEG and JPEG 2000", "",
             f"Command: `python benchmarks/hyperprior_study.py --scenes {' '.join(args.scenes)} --out {args.out}`.",
             f"Model: scale hyperprior N={cfg.n}, M={cfg.m}, {len(cfg.lambdas)} quality levels (λ "
             f"{', '.join(str(x) for x in cfg.lambdas)}), {cfg.steps} steps of batch {cfg.batch} × {cfg.patch}² px on "
             f"frames of scenes 300-301 (rooms) and 300 (street); key {cfg.key}, identity {model.identity[:16]} "
             f"({'loaded' if t_model < 30 else 'trained'} in {t_model:.0f} s). Settings: "
             f"`{json.dumps(asdict(cfg))}`.", "",
             "bytes: mean per image (the whole file: JPEG / J2K headers included; the hyperprior stream's 4-6 B "
             "header); model's bytes: the hyperprior's own −log2-likelihood estimate of its latents (z share: of it, the "
             "side information), which the coded bytes should track; PSNR of the pooled squared error; feature cos: "
             "efficientnet-lite0 feature of the decoded image "
             "against the original's (1 = re-extraction loses nothing).", ""]
    for scene in dict.fromkeys(r["scene"] for r in rows):
        for what in ("crop", "frame"):
            rr = [r for r in rows if r["scene"] == scene and r["images"] == what]
            lines += [f"## {scene}, {what}s ({int(rr[0]['n'])} images, mean {int(rr[0]['mean_px'])} px)", "",
                      "| method | level | bytes | bpp | PSNR dB | feature cos | encode ms | decode ms | model's bytes "
                      "(z share) |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
            lines += [f"| {r['method']} | {r['level']} | {r['bytes']:.0f} | {r['bpp']:.3f} | {r['psnr_db']:.2f} | "
                      f"{r['feature_cos']:.3f} | {r['encode_ms']:.1f} | {r['decode_ms']:.1f} | "
                      + (f"{r['model_bytes']:.0f} ({r['z_share']:.2f})" if r["model_bytes"] != "" else "") + " |"
                      for r in rr]
            lines += ["", "Bytes each codec needs for a PSNR / feature cosine (linear interpolation on its curve; "
                      "'≤ B': its smallest level already reaches it; '—': none does):", "", "| target | " + " | ".join(LEVELS) + " |",
                      "|---|" + "---:|" * len(LEVELS)]
            for key, targets in (("psnr_db", (26, 28, 30, 32)), ("feature_cos", (0.5, 0.6, 0.7, 0.8))):
                for t in targets:
                    lines.append(f"| {key} {t} | " + " | ".join(_bytes_at(rr, m, key, t) for m in LEVELS) + " |")
            lines.append("")
    (out / "results.md").write_text("\n".join(lines) + "\n")


def _bytes_at(rows: list[dict], method: str, key: str, target: float) -> str:
    """Bytes a codec needs to reach `target` (linear interpolation on its curve); '≤ B' where even its smallest
    level is past it, '—' where no level reaches it."""
    pts = sorted((r["bytes"], r[key]) for r in rows if r["method"] == method)
    if pts and pts[0][1] >= target:
        return f"≤ {pts[0][0]:.0f}"
    for (b0, v0), (b1, v1) in zip(pts, pts[1:]):
        if min(v0, v1) <= target <= max(v0, v1) and v1 != v0:
            return f"{b0 + (target - v0) * (b1 - b0) / (v1 - v0):.0f}"
    return "—"


def _plot(out: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    groups = list(dict.fromkeys((r["scene"], r["images"]) for r in rows))
    fig, axes = plt.subplots(2, len(groups), figsize=(4 * len(groups), 7), squeeze=False)
    for j, (scene, what) in enumerate(groups):
        for i, (key, label) in enumerate((("psnr_db", "PSNR (dB)"), ("feature_cos", "feature cosine"))):
            ax = axes[i, j]
            for method in LEVELS:
                rr = sorted((r for r in rows if r["scene"] == scene and r["images"] == what and r["method"] == method),
                            key=lambda r: r["bytes"])
                ax.plot([r["bytes"] for r in rr], [r[key] for r in rr], marker="o", ms=3, label=method)
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel("bytes per image")
            ax.set_ylabel(label)
            ax.set_title(f"{scene} {what}s", fontsize=9)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "rate_quality.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
