"""`ssrloc regime`: when does text-aided compression pay? A sweep of the image feature's strength (the sim sensor's
instance signal), the caption's detail and the bit depth over generated scenes, with, for each cell, how many
payload bytes each method needs to reach 90 % of the full feature's recall@1 and which method needs the fewest.

Per scene seed the scene is rendered once; each (strength, detail) maps it again with that sensor and captioner
(the frames are the same, the features and captions differ) and perceives its query traversal. Per cell:

    teacher_r1     R@1 of the full features (what SSR replicates)
    caption_r1     R@1 of the caption embeddings alone (what the caption knows)
    bytes_to_90pct the fewest payload bytes per object (vector + LLMZip caption) at which a method's R@1, averaged
                   over the scenes, reaches 0.9 × teacher_r1 (nan: never, up to the largest size swept)
    winner         the method with the fewest bytes_to_90pct
    ssr_bytes_ratio  the focus method's bytes_to_90pct over the best other method's (< 1: it pays); the focus is
                   `ssr` unless `focus` names another (e.g. `ssr2`), and is named in the column `focus`

A method that trains on the map's single views (`ssr2`) is fitted on the views the mapping of that cell kept.

Real backbones (`backbones`) are placed on the same axes: the scene mapped with the CNN's features and the sim
captions of the default detail gives their (teacher R@1, caption R@1).
"""

from __future__ import annotations

import csv
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ssrloc.compression import METHODS, fit, load_text_codec, load_text_embedder, retrieval_metrics
from ssrloc.compression.methods import SSR
from ssrloc.compression.ssr2 import ViewSet
from ssrloc.core.errors import UsageError
from ssrloc.core.io import atomic_output, check_output
from ssrloc.core.truth import CAPTION_DETAILS
from ssrloc.core.types import Progress, SceneKind, progress_for
from ssrloc.mapping import build_map, make_caption_backend, make_feature_backend, make_segmenter, perceive_sequence
from ssrloc.scenes import SceneConfig, load_dataset, make_scene, write_scene

from .codecs import RetrievalSet, codec_retrieval
from .compress import map_views
from .localize import CaptionCache
from .profile import Settings, as_settings, load_profile
from .provenance import run_record, write_settings_json
from .settings import DEFAULTS

REGIME_COLUMNS = ["sensor_strength", "caption_detail", "bits", "method", "teacher_r1", "caption_r1", "bytes_to_90pct",
                  "winner", "ssr_bytes_ratio", "focus"]
CURVE_COLUMNS = ["sensor_strength", "caption_detail", "bits", "method", "dims", "payload_bytes", "kb_per_element", "r1",
                 "r1_per_scene", "teacher_r1", "caption_r1"]
FOCUS = SSR.name  # the default method whose bytes ratio to the best other method each cell reports
DEFAULT_METHODS = (FOCUS, "pca-image", "pca-image+llmzip")
DEFAULT_DIMS = (2, 4, 8, 16, 32, 64, 128, 256)


@dataclass
class RegimeSummary:
    out: str
    rows: list[dict]
    backbones: list[dict]
    seconds: float


def _retrieval_set(ds, truth, features: str, embedder, seed: int,
                   with_views: bool = False) -> tuple[RetrievalSet, ViewSet | None]:
    """Map the scene's map traversal and perceive its query traversal with `truth`'s sensor and captioner; with
    `with_views`, the map's single views beside (None without, or where it kept none)."""
    prof = load_profile(ds.kind)
    m_seq, q_seq = ds.traversal(None, "map"), ds.traversal(None, "query")
    fb = make_feature_backend(features, truth, sim=prof.sensor)
    cb = make_caption_backend("sim", truth)
    omap = build_map(m_seq, make_segmenter("auto", truth, m_seq.name), fb, cb, np.random.default_rng(seed),
                     prof.mapper, prof.perception)
    obs = perceive_sequence(q_seq, make_segmenter("auto", truth, q_seq.name), fb, cb, prof.perception,
                            np.random.default_rng(seed + 1000), embedder=embedder)
    seen = [o for o in obs if len(o)]
    rs = RetrievalSet(f"{ds.kind.value}-{truth.seed}", omap.features, embedder.embed(omap.captions),
                      np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects]), list(omap.captions),
                      np.concatenate([o.features for o in seen]), np.concatenate([o.caption_emb for o in seen]),
                      np.concatenate([o.gt_ids for o in seen]))
    return rs, map_views(omap, embedder) if with_views else None


def _r1_full(rs: RetrievalSet) -> float:
    return retrieval_metrics(rs.query_features, rs.query_gt, rs.map_features, rs.map_gt)["recall_at_1"]


def _r1_caption(rs: RetrievalSet) -> float:
    return retrieval_metrics(rs.query_text, rs.query_gt, rs.map_text, rs.map_gt)["recall_at_1"]


def bytes_to_reach(points: list[tuple[float, float]], target: float) -> float:
    """The fewest payload bytes among (bytes, R@1) points whose R@1 reaches `target` (nan: none does)."""
    ok = [b for b, r in points if r >= target]
    return float(min(ok)) if ok else float("nan")


def run_regime(*, kind: str, out: Path, strengths: list[float], details: list[str], bits_list: list[int],
               scenes: int = 2, scene_seed: int = 0, methods: list[str] = list(DEFAULT_METHODS),
               dims: list[int] = list(DEFAULT_DIMS), backbones: list[str] = (), objects: int | None = None,
               frames: int | None = None, lm: str = DEFAULTS.lm, text_model: str = DEFAULTS.text_model,
               focus: str = FOCUS, overwrite: bool = False, profile: "Settings | Path | None" = None,
               progress: Progress = None) -> RegimeSummary:
    """profile: the run's Settings (or a TOML path): the kind's profile with it over, how every cell's codecs
    train (as `eval` and `compress` fit a map of the kind)."""
    t0 = time.perf_counter()
    k = SceneKind.parse(kind)
    prof = load_profile(k, profile)
    for d in details:
        if d not in CAPTION_DETAILS:
            raise UsageError(f"{d!r} is not one of {', '.join(CAPTION_DETAILS)}", param="detail")
    for s in strengths:
        if not (isinstance(s, (int, float)) and 0 <= s <= 100):
            raise UsageError(f"{s!r} is not a strength in [0, 100]", param="strength")
    for m in methods:
        if METHODS.get(m) is None or METHODS[m].image or METHODS[m].reference:
            raise UsageError(f"{m!r} is not a vector codec", param="methods")
    if focus not in methods:
        raise UsageError(f"{focus!r} is not among the methods swept ({', '.join(methods)})", param="focus")
    if not 1 <= scenes <= 100:
        raise UsageError(f"must be in 1..100, got {scenes}", param="scenes")
    out = Path(out)
    check_output(out, what="out", overwrite=overwrite)
    embedder = load_text_embedder(text_model)
    text_codec = load_text_codec("llmzip", lm=lm)
    cache = CaptionCache()
    cells = [(s, d) for s in strengths for d in details]
    # results[(strength, detail)] -> per scene: teacher, caption R@1 and (method, bits, dims) -> (bytes, R@1)
    results: dict[tuple, list[dict]] = {c: [] for c in cells}
    marks: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="ssrloc-regime-") as tmp:
        for i in range(scenes):
            seed = scene_seed + i
            root = Path(tmp) / f"{k.value}-{seed}"
            write_scene(make_scene(k, seed, SceneConfig(objects=objects, frames=frames)), root,
                        progress=progress_for(progress, f"render scene {i + 1}/{scenes}"))
            ds = load_dataset(root)
            for j, (s, d) in enumerate(cells):
                rs, views = _retrieval_set(ds, replace(ds.truth, sensor_strength=float(s), caption_detail=d), "sim",
                                           embedder, seed, with_views=any(METHODS[m].uses_views for m in methods))
                cap_b = float(np.mean([len(x) for x in cache.encode(text_codec, rs.captions)]))
                cell = {"teacher": _r1_full(rs), "caption": _r1_caption(rs), "points": {}}
                for bits in bits_list:
                    for m in methods:
                        for group in METHODS[m].sweep(dims, rs.map_features.shape[1], embedder.dim):
                            codec = fit(m, rs.map_features, rs.map_text, group, bits, seed=seed, ssr_cfg=prof.ssr,
                                        views=views if METHODS[m].uses_views else None, ssr2_cfg=prof.ssr2)
                            for c in group:
                                blobs = codec.encode_vectors(rs.map_features, rs.map_text if METHODS[m].needs_text else None, c)
                                payload = float(np.mean([len(b) for b in blobs])) + (cap_b if METHODS[m].uses_caption else 0)
                                cell["points"][(m, bits, c)] = (payload, codec_retrieval(codec, rs, c)["recall_at_1"])
                results[(s, d)].append(cell)
                if progress:
                    progress(f"cells of scene {i + 1}/{scenes}", j + 1, len(cells))
            for bb in backbones:  # real backbones on the same axes (default sensor strength and caption detail)
                rs, _ = _retrieval_set(ds, ds.truth, bb, embedder, seed)
                marks.append({"backbone": bb, "scene_seed": seed, "teacher_r1": _r1_full(rs), "caption_r1": _r1_caption(rs)})
    rows = []
    for (s, d), per_scene in results.items():
        teacher = float(np.mean([c["teacher"] for c in per_scene]))
        caption = float(np.mean([c["caption"] for c in per_scene]))
        for bits in bits_list:
            need = {}
            for m in methods:
                need[m] = bytes_to_reach([(b, r) for _, b, r, _ in _curve(per_scene, m, bits)], 0.9 * teacher)
            finite = {m: b for m, b in need.items() if np.isfinite(b)}
            winner = min(finite, key=finite.get) if finite else "none"
            others = [b for m, b in finite.items() if m != focus]
            ratio = need.get(focus, float("nan")) / min(others) if others else float("nan")
            for m in methods:
                rows.append({"sensor_strength": s, "caption_detail": d, "bits": bits, "method": m,
                             "teacher_r1": round(teacher, 4), "caption_r1": round(caption, 4),
                             "bytes_to_90pct": round(need[m], 2) if np.isfinite(need[m]) else float("nan"),
                             "winner": winner, "ssr_bytes_ratio": round(ratio, 3) if np.isfinite(ratio) else float("nan"),
                             "focus": focus})
    with atomic_output(out, what="out", overwrite=overwrite, folder=True) as tmp_out:
        write_settings_json(tmp_out, run_record(as_settings(profile), [k],
                                                {f"{k.value} {scene_seed + i}": "generated" for i in range(scenes)}))
        with open(tmp_out / "regime.csv", "w", newline="") as f:
            w = csv.DictWriter(f, REGIME_COLUMNS)
            w.writeheader()
            w.writerows(rows)
        if marks:
            with open(tmp_out / "backbones.csv", "w", newline="") as f:
                w = csv.DictWriter(f, list(marks[0]))
                w.writeheader()
                w.writerows(marks)
        _plot(rows, marks, tmp_out / "regime.png", k.value, focus)
        curves = _curves(results, bits_list, methods)
        with open(tmp_out / "curves.csv", "w", newline="") as f:
            w = csv.DictWriter(f, CURVE_COLUMNS)
            w.writeheader()
            w.writerows(curves)
        (tmp_out / "curves.md").write_text(_curves_md(curves, k.value, scene_seed, scenes))
        _plot_curves(curves, tmp_out / "curves.png", k.value)
    return RegimeSummary(str(out), rows, marks, round(time.perf_counter() - t0, 1))


def replot_regime(folder: Path) -> list[Path]:
    """Redraw regime.png (and curves.png when curves.csv is there) of a `regime` report folder from its CSVs."""
    folder = Path(folder)
    num = lambda r, keys: {k: (float(v) if k in keys else v) for k, v in r.items()}  # noqa: E731
    with open(folder / "regime.csv", newline="") as f:
        rows = [num(r, {"sensor_strength", "teacher_r1", "caption_r1", "bytes_to_90pct", "ssr_bytes_ratio"})
                for r in csv.DictReader(f)]
    for r in rows:
        r["bits"] = int(r["bits"])
    marks = []
    if (folder / "backbones.csv").exists():
        with open(folder / "backbones.csv", newline="") as f:
            marks = [num(r, {"teacher_r1", "caption_r1"}) for r in csv.DictReader(f)]
    kind = folder.name
    if (folder / "curves.md").exists():  # "# R@1 ... (KIND, scene seeds ...)"
        head = (folder / "curves.md").read_text().splitlines()[0]
        kind = head.split("(", 1)[1].split(",", 1)[0] if "(" in head else kind
    out = [folder / "regime.png"]
    _plot(rows, marks, out[0], kind, rows[0]["focus"] if rows else FOCUS)
    if (folder / "curves.csv").exists():
        with open(folder / "curves.csv", newline="") as f:
            curves = [num(r, {"sensor_strength", "payload_bytes", "kb_per_element", "r1", "teacher_r1", "caption_r1"})
                      for r in csv.DictReader(f)]
        for r in curves:
            r["bits"] = int(r["bits"])
        _plot_curves(curves, folder / "curves.png", kind)
        out.append(folder / "curves.png")
    return out


def _curve(per_scene: list[dict], method: str, bits: int) -> list[tuple[int, float, float, list[float]]]:
    """One method's swept sizes at one bit depth in one cell: (dims, payload bytes and R@1 averaged over the scenes,
    the per-scene R@1), smallest size first."""
    keys = sorted({key for c in per_scene for key in c["points"] if key[:2] == (method, bits)}, key=lambda key: key[2])
    return [(key[2], float(np.mean([c["points"][key][0] for c in per_scene])),
             float(np.mean([c["points"][key][1] for c in per_scene])), [c["points"][key][1] for c in per_scene])
            for key in keys]


def _curves(results: dict[tuple, list[dict]], bits_list: list[int], methods: list[str]) -> list[dict]:
    """Every swept point of every cell (`_curve`), the rows `curves.csv` holds and the quantization table / rate
    curves are drawn from."""
    out = []
    for (s, d), per_scene in results.items():
        teacher = round(float(np.mean([c["teacher"] for c in per_scene])), 4)
        caption = round(float(np.mean([c["caption"] for c in per_scene])), 4)
        for bits in bits_list:
            for m in methods:
                for dims, b, r, per in _curve(per_scene, m, bits):
                    out.append({"sensor_strength": s, "caption_detail": d, "bits": bits, "method": m, "dims": dims,
                                "payload_bytes": round(b, 2), "kb_per_element": round(b / 1024, 5), "r1": round(r, 4),
                                "r1_per_scene": ";".join(f"{x:.4f}" for x in per), "teacher_r1": teacher,
                                "caption_r1": caption})
    return out


def _curves_md(curves: list[dict], kind: str, scene_seed: int, scenes: int) -> str:
    """The quantization table: per cell, R@1 (payload B/object) of each method x dims at each bit depth."""
    lines = [f"# R@1 of the query detections against payload bytes ({kind}, scene seeds {scene_seed}..{scene_seed + scenes - 1},"
             " means over the scenes)", ""]
    for cell in dict.fromkeys((r["sensor_strength"], r["caption_detail"]) for r in curves):
        rows = [r for r in curves if (r["sensor_strength"], r["caption_detail"]) == cell]
        bits_list = sorted({r["bits"] for r in rows}, reverse=True)
        lines += [f"## sensor strength {cell[0]:g}, caption detail {cell[1]}: full-feature R@1 {rows[0]['teacher_r1']:.3f},"
                  f" caption alone {rows[0]['caption_r1']:.3f}", "",
                  "| method | dims | " + " | ".join(f"{b}-bit R@1 (B)" for b in bits_list) + " |",
                  "|---|---:|" + "---:|" * len(bits_list)]
        at = {(r["method"], r["dims"], r["bits"]): r for r in rows}
        for m, c in dict.fromkeys((r["method"], r["dims"]) for r in rows):
            cells = [f"{at[(m, c, b)]['r1']:.3f} ({at[(m, c, b)]['payload_bytes']:.1f})" if (m, c, b) in at else "—"
                     for b in bits_list]
            lines.append(f"| {m} | {c} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _plot_curves(curves: list[dict], path: Path, kind: str) -> None:
    """R@1 against KB per element (log x, as the paper's figures), one panel per (cell, bit depth), a line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = list(dict.fromkeys((r["sensor_strength"], r["caption_detail"]) for r in curves))
    bits_list = sorted({r["bits"] for r in curves}, reverse=True)
    fig, axes = plt.subplots(len(cells), len(bits_list), figsize=(4.2 * len(bits_list), 3.4 * len(cells)),
                             squeeze=False, sharey=True)
    for i, cell in enumerate(cells):
        for j, bits in enumerate(bits_list):
            ax = axes[i][j]
            rows = [r for r in curves if (r["sensor_strength"], r["caption_detail"]) == cell and r["bits"] == bits]
            for m in dict.fromkeys(r["method"] for r in rows):
                pts = sorted((r["kb_per_element"], r["r1"]) for r in rows if r["method"] == m)
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=3, label=m)
            if rows:
                ax.axhline(rows[0]["teacher_r1"], ls=":", c="k", lw=0.8, label="full feature")
            ax.set_xscale("log")
            ax.set_title(f"{kind}, s{cell[0]:g} {cell[1]}, {bits}-bit", fontsize=8)
            ax.set_xlabel("KB per element (payload)")
            ax.set_ylabel("R@1")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot(rows: list[dict], marks: list[dict], path: Path, kind: str, focus: str = FOCUS) -> None:
    """The phase diagram: each cell at (teacher R@1, caption R@1), coloured by log2 of the focus method's bytes over
    the best other method's (blue: it pays, red: it does not; grey: no method reaches 90 % of the teacher), one panel
    per bit depth; the real backbones as stars, inside the axes wherever they fall."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bits_list = sorted({r["bits"] for r in rows}, reverse=True)
    fig, axes = plt.subplots(1, len(bits_list), figsize=(5.2 * len(bits_list), 4.4), squeeze=False)
    for ax, bits in zip(axes[0], bits_list):
        cells = {(r["sensor_strength"], r["caption_detail"]): r for r in rows if r["bits"] == bits and r["method"] == focus}
        for (s, d), r in cells.items():
            ratio = r["ssr_bytes_ratio"]
            if r["winner"] == "none":  # no method reaches 90 % of the teacher: nothing to compare (grey)
                ax.scatter(r["teacher_r1"], r["caption_r1"], c="lightgrey", s=120, edgecolors="k")
            else:
                v = np.log2(ratio) if np.isfinite(ratio) else (3.0 if r["winner"] != focus else -3.0)
                ax.scatter(r["teacher_r1"], r["caption_r1"], c=[[v]], cmap="coolwarm", vmin=-2, vmax=2, s=120,
                           edgecolors="k")
            ax.annotate(f"s{s:g} {d[:4]}\n{r['winner']}", (r["teacher_r1"], r["caption_r1"]), fontsize=6,
                        xytext=(4, 4), textcoords="offset points")
        for m in marks:
            ax.scatter(m["teacher_r1"], m["caption_r1"], marker="*", s=220, c="gold", edgecolors="k", zorder=3)
            ax.annotate(m["backbone"], (m["teacher_r1"], m["caption_r1"]), fontsize=7, xytext=(4, -10),
                        textcoords="offset points")
        lim = [0, 1.05 * max([r[k] for r in list(rows) + list(marks) for k in ("teacher_r1", "caption_r1")] + [0.1])]
        ax.plot(lim, lim, ls=":", c="grey", lw=0.8)
        ax.set_xlim(lim); ax.set_ylim(lim)
        ax.set_xlabel("teacher R@1 (full image feature)")
        ax.set_ylabel("caption R@1 (caption embedding alone)")
        ax.set_title(f"{kind}, {bits}-bit vectors: log2 {focus} bytes / best other (blue: {focus} pays)", fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
