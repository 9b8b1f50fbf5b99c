"""`ssrloc` command line: each command is a thin parser over one library function (DESIGN §7)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

from .errors import SsrlocError, UsageError


class _Bars:
    """tqdm bars keyed by label, on stderr."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.bars = enabled and sys.stderr.isatty() or os.environ.get("SSRLOC_PROGRESS") == "1", {}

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


def _emit(args, summary: dict, lines: list[str]) -> None:
    for line in lines:
        print(line)
    if args.json:
        print(json.dumps(summary, default=str))


def _quiet_libraries() -> None:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
    warnings.filterwarnings("ignore")
    try:
        from transformers.utils import logging as hf_logging

        hf_logging.set_verbosity_error()
        hf_logging.disable_progress_bar()
    except ImportError:
        pass


def cmd_scene(args) -> None:
    from .pipeline import make_dataset

    s = make_dataset(args.kind, args.seed, Path(args.out), Path(args.path) if args.path else None,
                     args.full_resolution, args.overwrite, _Bars())
    _emit(args, s, [f"wrote {s['kind']} scene (seed {s['seed']}, {s['objects']} objects, {s['width']}x{s['height']}) to {s['out']}",
                    "  traversals: " + ", ".join(f"{k} ({v} frames)" for k, v in s["traversals"].items()),
                    f"  top-down view: {s['topdown']}  ({s['seconds']:.1f} s)"])


def cmd_map(args) -> None:
    from .pipeline import map_dataset

    _, s = map_dataset(Path(args.dataset), Path(args.out), args.features, args.captions, args.segmenter, args.traversal,
                       args.seed, _Bars(), args.ply)
    lines = [f"mapped {s['frames']} frames of '{s['traversal']}' -> {s['objects']} objects in {args.out} ({s['frames_per_s']} frames/s)"]
    if "recovered" in s:
        lines.append(f"  vs ground truth: recovered {100 * s['recovered']:.1f}% ({s['found']}/{s['observable']} observable), "
                     f"spurious {100 * s['spurious']:.1f}%, median centroid error {s['median_centroid_error_m']:.3f} m")
    _emit(args, s, lines)


def cmd_compress(args) -> None:
    from .pipeline import compress_map, parse_dims

    _, s = compress_map(Path(args.map), args.method, parse_dims(args.dims), args.bits, Path(args.out), args.seed,
                        progress=_Bars())
    lines = [f"{s['method']} container: {args.out} ({s['file_bytes']} bytes, {s['objects']} objects, trained in {s['train_s']:.2f} s)",
             "  memory per object (vector + caption bytes): " + ", ".join(
                 f"{c} dims: {b:.1f} B" for c, b in s["bytes_per_object"].items())]
    _emit(args, s, lines)


def cmd_inspect(args) -> None:
    from .pipeline import inspect_container

    s = inspect_container(Path(args.container))
    _emit(args, s, [f"{args.container}: OK, {s['objects']} objects, method {s['method']}, {s['dims']} dims at {s['bits']} bits",
                    f"  {s['bytes_per_object']:.1f} B/object ({s['vector_bytes']:.1f} vector + {s['caption_bytes']:.1f} caption), "
                    f"file {s['file_bytes']} bytes"])


def cmd_localize(args) -> None:
    from .pipeline import localize_dataset

    s = localize_dataset(Path(args.dataset), Path(args.map), args.dims, args.particles, args.features, args.captions,
                         args.segmenter, args.traversal, args.seed, args.global_init, args.rrd, args.spawn, args.traj_out, _Bars())
    lines = [f"localized {s['frames']} frames of '{s['traversal']}' with {s['method']}@{s['dims']} ({s['bytes_per_object']:.1f} B/object)",
             f"  APE RMSE {s['ape_rmse_m']:.3f} m, rotation error {s['rot_err_deg']:.2f} deg, success {100 * s['success_rate']:.1f}%, "
             f"converged at frame {s['convergence_frame']}, {s['ms_per_update']:.2f} ms/update"]
    if "note" in s:
        lines.append(f"  note: {s['note']}")
    if args.traj_out:
        lines.append(f"  trajectories: {args.traj_out}.{{est,gt}}.{{tum,kitti}}")
    if args.rrd:
        lines.append(f"  rerun recording: {args.rrd}")
    _emit(args, s, lines)


def _table(rows: list[dict]) -> list[str]:
    out = [f"{'method':<18}{'dims':>5}{'B/obj':>9}{'APE [m]':>16}{'success':>9}{'R@1':>7}"]
    for r in rows:
        out.append(f"{r['method']:<18}{r['dims']:>5}{r['bytes_per_object']:>9.1f}{r['ape_rmse_m']:>9.3f} ± {r['ape_std_m']:<5.3f}"
                   f"{r['success_rate']:>8.2f}{r['recall_at_1']:>8.3f}")
    return out


def cmd_eval(args) -> None:
    from .evaluate import evaluate
    from .pipeline import parse_dims

    s = evaluate(Path(args.dataset), Path(args.out), [m.strip() for m in args.methods.split(",") if m.strip()],
                 parse_dims(args.dims), args.features, args.captions, args.segmenter, args.bits, args.seeds, args.particles,
                 args.global_init, progress=_Bars())
    _emit(args, {"report_dir": s["report_dir"], "seconds": s["seconds"]},
          _table(s["rows"]) + [f"report: {s['report_dir']}/results.md, results.csv, ape_vs_kb.png ({s['seconds']:.0f} s)"])


def cmd_demo(args) -> None:
    from .evaluate import evaluate
    from .pipeline import make_dataset

    t0 = time.perf_counter()
    out = Path(args.out)
    data = out / "dataset"
    bars = _Bars()
    if not (data / "scene.json").is_file():
        make_dataset("replica", args.seed, data, progress=bars)
    if args.quick:
        methods, dims, seeds, particles, rrd = ["full", "pca-image"], [8, 32], 1, 500, ("pca-image", 8)
    else:
        methods, dims, seeds, particles, rrd = ["full", "ssr", "pca-image", "pca-image+llmzip"], [4, 8, 16, 32], 2, 1000, ("ssr", 16)
    s = evaluate(data, out / "report", methods, dims, seeds=seeds, particles=particles, global_init=args.global_init,
                 rrd_for=rrd, progress=bars)
    secs = time.perf_counter() - t0
    _emit(args, {"report_dir": s["report_dir"], "rrd": s["rrd"], "seconds": round(secs, 1)},
          [f"demo: replica scene (seed {args.seed}) in {data}"] + _table(s["rows"]) +
          [f"report: {s['report_dir']}/results.md, results.csv, ape_vs_kb.png",
           f"rerun recording: {s['rrd']}  (open with: rerun {s['rrd']})", f"done in {secs:.0f} s"])


def build_parser() -> argparse.ArgumentParser:
    from ssrloc.compression.methods import METHODS

    p = argparse.ArgumentParser(prog="ssrloc", description="Object-centric MCL with text-aided map compression (SSR).")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--json", action="store_true", help="print one JSON object with the figures as the last line")
        sp.add_argument("--seed", type=int, default=0)
        return sp

    def backends(sp):
        sp.add_argument("--features", default="sim", help="sim | efficientnet-lite0 | hf:<id or path>")
        sp.add_argument("--captions", default="sim", help="sim | hf:<id or path>")
        sp.add_argument("--segmenter", default="gt", help="gt | geometric")
        sp.add_argument("--traversal", default=None, help="traversal name (default: map -> first, localize -> second)")

    s = common(sub.add_parser("scene", help="generate a dataset in the standard layouts"))
    s.add_argument("--kind", required=True, help="replica | kitti")
    s.add_argument("--path", default=None, help="KITTI poses file or TUM trajectory to build the scene around")
    s.add_argument("--out", required=True)
    s.add_argument("--full-resolution", action="store_true")
    s.add_argument("--overwrite", action="store_true")
    s.set_defaults(func=cmd_scene)

    s = common(sub.add_parser("map", help="build an object map from a dataset's map traversal"))
    s.add_argument("dataset"); backends(s); s.add_argument("--out", required=True)
    s.add_argument("--ply", action="store_true", help="also write points/<id>.ply per object")
    s.set_defaults(func=cmd_map)

    s = common(sub.add_parser("compress", help="compress an object map into a .ssrz container"))
    s.add_argument("map"); s.add_argument("--method", default="ssr", help=" | ".join(METHODS))
    s.add_argument("--dims", default="8,16,32"); s.add_argument("--bits", type=int, default=8)
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_compress)

    s = common(sub.add_parser("inspect", help="validate and summarise a .ssrz container"))
    s.add_argument("container")
    s.set_defaults(func=cmd_inspect)

    s = common(sub.add_parser("localize", help="run MCL on a query traversal against a container"))
    s.add_argument("dataset"); backends(s); s.add_argument("--map", required=True)
    s.add_argument("--dims", type=int, default=None, help="prefix size to decode (nested methods)")
    s.add_argument("--particles", type=int, default=2000)
    s.add_argument("--global", dest="global_init", action="store_true", help="global localization (no initial pose)")
    s.add_argument("--rrd", default=None); s.add_argument("--spawn", action="store_true")
    s.add_argument("--traj-out", default=None)
    s.set_defaults(func=cmd_localize)

    s = common(sub.add_parser("eval", help="sweep methods x dims x seeds: APE vs bytes per object"))
    s.add_argument("dataset"); backends(s)
    s.add_argument("--methods", default="full,ssr,pca-image,ae-image,pca-text,pca-image+llmzip")
    s.add_argument("--dims", default="4,8,16,32,64"); s.add_argument("--bits", type=int, default=8)
    s.add_argument("--seeds", type=int, default=3); s.add_argument("--particles", type=int, default=1000)
    s.add_argument("--global", dest="global_init", action="store_true")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_eval)

    s = common(sub.add_parser("demo", help="scene -> map -> compress -> localize -> report, on the offline defaults"))
    s.add_argument("--out", default="ssrloc-demo"); s.add_argument("--quick", action="store_true")
    s.add_argument("--global", dest="global_init", action="store_true")
    s.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _quiet_libraries()
    try:
        args.func(args)
    except SsrlocError as e:
        print(f"ssrloc {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
