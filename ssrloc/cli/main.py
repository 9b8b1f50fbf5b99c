"""`ssrloc` command line: one thin parser per command over one library function (DESIGN §7).

Every failure is one line on stderr naming the file, record or argument: exit 2 for a usage error,
1 for anything that went wrong at run time; `--debug` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
import traceback
import warnings
from pathlib import Path

from ssrloc import __version__
from ssrloc.compression import METHODS
from ssrloc.core.errors import SsrlocError, UsageError
from ssrloc.core.io import atomic_output
from ssrloc.experiments.compress import compress_map, inspect_container
from ssrloc.experiments.evaluate import evaluate
from ssrloc.experiments.localize import localize_dataset
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.settings import DEFAULTS

from .output import Bars, emit, fmt_bytes, results_table


# ---------------------------------------------------------------- argument types
def _int_in(lo: int, hi: int | None = None):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi if hi is not None else '∞'}, got {v}")
        return v
    return parse


def _int_list(text: str) -> list[int]:
    try:
        vals = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not vals or min(vals) < 1 or max(vals) > 65535:
        raise argparse.ArgumentTypeError(f"expected integers in 1..65535, got {text!r}")
    return vals


def _name_list(text: str) -> list[str]:
    vals = [x.strip() for x in str(text).split(",") if x.strip()]
    if not vals:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return vals


def _csv(values) -> str:
    return ",".join(map(str, values))


# ---------------------------------------------------------------- commands
def cmd_scene(args) -> tuple[object, list[str]]:

    s = make_dataset(kind=args.kind, seed=args.seed, out=Path(args.out), path=Path(args.path) if args.path else None,
                     full_resolution=args.full_resolution, overwrite=args.overwrite, progress=args.bars)
    return s, [f"wrote {s.kind} scene (seed {s.seed}, {s.objects} objects, {s.width}x{s.height}) to {s.out}",
               "  traversals: " + ", ".join(f"{k} ({v} frames, {s.length_m[k]:.0f} m)" for k, v in s.frames.items()),
               f"  top-down view: {s.topdown}  ({s.seconds:.1f} s)"]


def cmd_map(args):

    _, s = map_dataset(dataset=Path(args.dataset), out=Path(args.out), features=args.features, captions=args.captions,
                       segmenter=args.segmenter, traversal=args.traversal, seed=args.seed, with_points=args.ply,
                       overwrite=args.overwrite, profile=args.profile, progress=args.bars)
    lines = [f"mapped {s.frames} frames of '{s.traversal}' -> {s.objects} objects in {s.out} ({s.frames_per_s} frames/s)"]
    if s.recovered is not None:
        lines.append(f"  vs ground truth: recovered {100 * s.recovered:.1f}% ({s.found}/{s.observable} observable), "
                     f"spurious {100 * s.spurious:.1f}%, median centroid error {s.median_centroid_error_m:.3f} m")
    return s, lines


def cmd_compress(args):

    sizes = [args.quality] if args.quality is not None else args.dims
    _, s = compress_map(map_dir=Path(args.map), method=args.method, dims=sizes, bits=args.bits, out=Path(args.out),
                        seed=args.seed, lm=args.lm, text_model=args.text_model, overwrite=args.overwrite,
                        progress=args.bars)
    return s, [f"{s.method} container: {s.out} ({fmt_bytes(s.file_bytes)}, {s.objects} objects, trained in {s.train_s:.2f} s)",
               "  payload per object (vector + caption): " + ", ".join(
                   f"{c}: {b:.1f} B" for c, b in s.bytes_per_object.items()),
               f"  file per object: {s.file_bytes_per_object:.1f} B (fixed {fmt_bytes(s.fixed_bytes)} of header and codec "
               f"parameters, {s.record_overhead_bytes} B per record)"]


def cmd_inspect(args):

    s = inspect_container(Path(args.container))
    return s, [f"{s.path}: OK, {s.objects} objects, method {s.method}, {s.dims} dims at {s.bits} bits",
               f"  {s.bytes_per_object:.1f} B/object payload ({s.vector_bytes:.1f} vector + {s.caption_bytes:.1f} caption), "
               f"file {fmt_bytes(s.file_bytes)} = {s.file_bytes_per_object:.1f} B/object"]


def cmd_localize(args):

    s = localize_dataset(dataset=Path(args.dataset), map_path=Path(args.map), dims=args.dims, particles=args.particles,
                         features=args.features, captions=args.captions, segmenter=args.segmenter,
                         traversal=args.traversal, seed=args.seed, global_init=args.global_init,
                         rrd=Path(args.rrd) if args.rrd else None, spawn=args.spawn,
                         traj_out=Path(args.traj_out) if args.traj_out else None, lm=args.lm, text_model=args.text_model,
                         profile=args.profile, overwrite=args.overwrite, progress=args.bars)
    lines = [f"localized {s.frames} frames of '{s.traversal}' ({s.mode}) with {s.method}@{s.dims} "
             f"({s.bytes_per_object:.1f} B/object payload, {s.file_bytes_per_object:.1f} B/object file)",
             f"  APE RMSE {s.ape_rmse_m:.3f} m, rotation error {s.rot_err_deg:.2f} deg, success {100 * s.success_rate:.1f}%, "
             f"converged at frame {s.convergence_frame}, {s.ms_per_update:.2f} ms/update"]
    if s.note:
        lines.append(f"  note: {s.note}")
    if s.trajectories:
        lines.append(f"  trajectories: {args.traj_out}.{{est,gt}}.{{tum,kitti}}")
    if s.rrd:
        lines.append(f"  rerun recording: {s.rrd}")
    return s, lines


def cmd_eval(args):

    s = evaluate(dataset=Path(args.dataset), out=Path(args.out), methods=args.methods, dims=args.dims,
                 features=args.features, captions=args.captions, segmenter=args.segmenter, bits=args.bits,
                 seeds=args.seeds, particles=args.particles, global_init=args.global_init, lm=args.lm,
                 text_model=args.text_model, overwrite=args.overwrite, progress=args.bars)
    summary = {"report_dir": s.report_dir, "seconds": s.seconds, "caption_decodes": s.caption_decodes, "rows": s.rows}
    return summary, results_table(s.rows) + [f"report: {s.report_dir}/results.md, results.csv, ape_vs_kb.png "
                                             f"({s.seconds:.0f} s)"]


def cmd_demo(args):
    t0 = time.perf_counter()
    out = Path(args.out)
    if args.quick:
        methods, dims, seeds, particles, rrd = ["full", "pca-image"], [8, 32], 1, 500, ("pca-image", 8)
    else:
        methods, dims, seeds, particles, rrd = ["full", "ssr", "pca-image", "pca-image+llmzip"], [4, 8, 16, 32], 2, 1000, ("ssr", 16)
    with atomic_output(out, what="--out", overwrite=args.overwrite, folder=True) as tmp:
        make_dataset(kind="replica", seed=args.seed, out=tmp / "dataset", progress=args.bars)
        s = evaluate(dataset=tmp / "dataset", out=tmp / "report", methods=methods, dims=dims, seeds=seeds,
                     particles=particles, global_init=args.global_init, rrd_for=rrd, progress=args.bars)
    secs = time.perf_counter() - t0
    rrd_path = out / "report" / Path(s.rrd).name if s.rrd else None
    summary = {"report_dir": str(out / "report"), "rrd": None if rrd_path is None else str(rrd_path),
               "seconds": round(secs, 1), "rows": s.rows}
    return summary, ([f"demo: replica scene (seed {args.seed}) in {out / 'dataset'}"] + results_table(s.rows) +
                     [f"report: {out / 'report'}/results.md, results.csv, ape_vs_kb.png",
                      f"rerun recording: {rrd_path}  (open with: rerun {rrd_path})", f"done in {secs:.0f} s"])


# ---------------------------------------------------------------- parser
class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (`ssrloc CMD: error: ...`, exit 2) instead of usage + error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _common(sp: argparse.ArgumentParser, seed_help: str = "random seed") -> argparse.ArgumentParser:
    sp.add_argument("--json", action="store_true", help="print one JSON object with the figures as the last line")
    sp.add_argument("--seed", type=_int_in(0, 2**32 - 1), default=DEFAULTS.seed, help=seed_help)
    sp.add_argument("--overwrite", action="store_true", help="replace an existing output (never an input)")
    sp.add_argument("--quiet", action="store_true", help="no progress bars")
    sp.add_argument("--debug", action="store_true", help="show a traceback on error")
    return sp


def _backends(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--features", default=DEFAULTS.features, help="image features: sim | efficientnet-lite0 | hf:<id or path>")
    sp.add_argument("--captions", default=DEFAULTS.captions, help="captioner: sim | hf:<id or path>")
    sp.add_argument("--segmenter", default=DEFAULTS.segmenter, choices=["gt", "geometric"],
                    help="gt: the dataset's instance masks; geometric: planes + DBSCAN on depth")
    sp.add_argument("--traversal", default=None,
                    help="traversal name (default: map -> the first, localize/eval -> the second, or the first)")
    sp.add_argument("--profile", type=Path, default=None, help="TOML file overriding the per-kind settings")


def _models(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--lm", default=DEFAULTS.lm, help="LLMZip language model: smollm2 (offline) | transformers id or path")
    sp.add_argument("--text-model", default=DEFAULTS.text_model,
                    help="caption embedder: all-minilm-l6-v2 (offline) | sentence-transformers id or path")


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = _Parser(prog="ssrloc", formatter_class=fmt,
                                description="Object-centric Monte-Carlo localization with text-aided map compression (SSR).")
    p.add_argument("--version", action="version", version=f"ssrloc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    s = _common(sub.add_parser("scene", help="generate a dataset in the standard layouts", formatter_class=fmt),
                "scene seed (layout, objects, paths, sensor noise)")
    s.add_argument("--kind", required=True, choices=["replica", "kitti"], help="scene kind")
    s.add_argument("--path", default=None, help="KITTI poses, Replica traj.txt or TUM file to build the scene around")
    s.add_argument("--out", required=True, help="dataset folder to write")
    s.add_argument("--full-resolution", action="store_true", help="render at the real cameras' resolution")
    s.set_defaults(func=cmd_scene)

    s = _common(sub.add_parser("map", help="build an object map from a dataset's map traversal", formatter_class=fmt),
                "seed of the simulated sensors")
    s.add_argument("dataset", help="dataset folder (ssrloc scene output, a Replica scene, a KITTI odometry root)")
    _backends(s)
    s.add_argument("--out", required=True, help="object map folder to write")
    s.add_argument("--ply", action="store_true", help="also write points/<id>.ply per object")
    s.set_defaults(func=cmd_map)

    s = _common(sub.add_parser("compress", help="compress an object map into a .ssrz container", formatter_class=fmt),
                "seed of the codec's training")
    s.add_argument("map", help="object map folder (ssrloc map output)")
    s.add_argument("--method", default=DEFAULTS.method, choices=list(METHODS), help="compression method")
    s.add_argument("--dims", type=_int_list, default=list(DEFAULTS.dims), help="vector sizes (nested methods: all at once)")
    s.add_argument("--quality", type=_int_in(1, 100), default=None,
                   help="jpeg: JPEG quality 1..100; jp2: target PSNR in dB (image methods, instead of --dims)")
    s.add_argument("--bits", type=int, default=DEFAULTS.bits, choices=[32, 16, 8, 6, 4], help="bits per vector dimension")
    s.add_argument("--out", required=True, help=".ssrz container to write")
    _models(s)
    s.set_defaults(func=cmd_compress)

    s = _common(sub.add_parser("inspect", help="validate and summarise a .ssrz container", formatter_class=fmt))
    s.add_argument("container", help=".ssrz container")
    s.set_defaults(func=cmd_inspect)

    s = _common(sub.add_parser("localize", help="run MCL on a query traversal against a container", formatter_class=fmt),
                "filter seed")
    s.add_argument("dataset", help="dataset folder")
    _backends(s)
    s.add_argument("--map", required=True, help=".ssrz container to localize against")
    s.add_argument("--dims", type=_int_in(1, 65535), default=None, help="prefix size to decode (nested methods; default: stored)")
    s.add_argument("--particles", type=_int_in(1, DEFAULTS.max_particles), default=DEFAULTS.particles, help="particles")
    s.add_argument("--global", dest="global_init", action="store_true", help="global localization (no initial pose)")
    s.add_argument("--rrd", default=None, help="write a rerun recording here")
    s.add_argument("--spawn", action="store_true", help="stream to a spawned rerun viewer")
    s.add_argument("--traj-out", default=None, help="write PREFIX.{est,gt}.{tum,kitti} (evo_ape reproduces the APE)")
    _models(s)
    s.set_defaults(func=cmd_localize)

    s = _common(sub.add_parser("eval", help="sweep methods x dims x seeds: APE vs bytes per object", formatter_class=fmt))
    s.add_argument("dataset", help="dataset folder")
    _backends(s)
    s.add_argument("--methods", type=_name_list, default=list(DEFAULTS.methods), help="methods, comma-separated: " + _csv(METHODS))
    s.add_argument("--dims", type=_int_list, default=list(DEFAULTS.dims), help="vector sizes")
    s.add_argument("--bits", type=int, default=DEFAULTS.bits, choices=[32, 16, 8, 6, 4], help="bits per vector dimension")
    s.add_argument("--seeds", type=_int_in(1, 1000), default=DEFAULTS.seeds, help="filter seeds per (method, dims)")
    s.add_argument("--particles", type=_int_in(1, DEFAULTS.max_particles), default=DEFAULTS.particles, help="particles")
    s.add_argument("--global", dest="global_init", action="store_true", help="global localization (no initial pose)")
    s.add_argument("--out", required=True, help="report folder to write")
    _models(s)
    s.set_defaults(func=cmd_eval)

    s = _common(sub.add_parser("demo", help="scene -> map -> compress -> localize -> report, offline defaults",
                               formatter_class=fmt), "scene seed")
    s.add_argument("--out", default="ssrloc-demo", help="folder for the dataset and the report")
    s.add_argument("--quick", action="store_true", help="two methods, two sizes, one seed (seconds)")
    s.add_argument("--global", dest="global_init", action="store_true", help="global localization (no initial pose)")
    s.set_defaults(func=cmd_demo)
    return p


def _quiet_libraries() -> None:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
    warnings.filterwarnings("ignore")


def _sigterm(signum, frame):  # turn SIGTERM into an exception so outputs in progress are cleaned up
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _quiet_libraries()
    args.bars = Bars(enabled=not args.quiet)
    if hasattr(signal, "SIGTERM") and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _sigterm)
    prog = f"ssrloc {args.command}"
    try:
        summary, lines = args.func(args)
    except KeyboardInterrupt:
        args.bars.close()
        print(f"{prog}: interrupted; nothing partial was left behind", file=sys.stderr)
        return 130
    except Exception as e:  # one line per failure, the traceback only with --debug
        args.bars.close()
        if args.debug:
            traceback.print_exc()
        if isinstance(e, UsageError):
            print(f"{prog}: error: {e}", file=sys.stderr)
            return 2
        if isinstance(e, SsrlocError):
            msg = str(e)
        elif isinstance(e, OSError):
            msg = f"{e.filename + ': ' if getattr(e, 'filename', None) else ''}{e.strerror or e}"
        elif isinstance(e, MemoryError):
            msg = "out of memory (try fewer particles, frames or objects)"
        else:
            msg = f"internal error ({type(e).__name__}: {str(e)[:200]}); rerun with --debug and report it"
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 1
    args.bars.close()
    emit(args.json, summary, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
