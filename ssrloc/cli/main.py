"""`ssrloc` command line: one thin parser per command over one library function (DESIGN §7).

Every failure is one line on stderr naming the file, record or argument: exit 2 for a usage error,
1 for anything that went wrong at run time; `--debug` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import sys
import time
import traceback
import warnings
from pathlib import Path

from ssrloc import __version__
from ssrloc.compression import (BITS, DEFAULT_VECTOR_CODE, IMAGE_METHODS, METHODS, TEXT_CODECS, SSR2Config, SSRConfig,
                                is_portable_text_codec, load_plugins, read_codec)
from ssrloc.core.errors import SsrlocError, UsageError
from ssrloc.core.io import atomic_output
from ssrloc.core.types import LocalizationMode, SceneKind
from ssrloc.mapping.segment import SEGMENTERS
from ssrloc.mcl import MCLConfig
from ssrloc.core.truth import CAPTION_DETAILS, MOTIONS
from ssrloc.mcl.filter import MCL_RULES
from ssrloc.experiments.codecs import (check_validation, make_corpus, train_codec, train_codec_kinds, training_seeds,
                                      validate_codec)
from ssrloc.experiments.federated import train_codec_federated
from ssrloc.experiments.compress import append_map, compress_map, inspect_container, parse_budget_proxy, recode_container
from ssrloc.experiments.evaluate import evaluate
from ssrloc.experiments.localize import localize_dataset
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.profile import Settings
from ssrloc.experiments.settings import DEFAULTS
from ssrloc.experiments.sweep import make_runner
from ssrloc.experiments.regime import FOCUS as REGIME_FOCUS
from ssrloc.experiments.regime import run_regime
from ssrloc.experiments.vpr import run_vpr

from .output import Bars, emit, fmt_bytes, results_table


# ---------------------------------------------------------------- argument types
class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows '(default: X)' unless the help line already says what the default is, the option is required, or
    it has no default (None) or is a switch."""

    def _get_help_string(self, action):
        h = action.help or ""
        if "default" in h or action.required or action.default is None or action.default is False \
                or action.default is argparse.SUPPRESS or not action.option_strings:
            return h
        return super()._get_help_string(action)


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


def _seed_range(text: str) -> list[int]:
    try:
        if ".." in text:
            a, b = (int(x) for x in text.split(".."))
            seeds = list(range(a, b + 1))
        else:
            seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A..B or A,B,C, got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(seeds) > 1000 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected 1..1000 distinct seeds >= 0, got {text!r}")
    return seeds


def _int_list(text: str) -> list[int]:
    try:
        vals = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not vals or min(vals) < 1 or max(vals) > 65535:
        raise argparse.ArgumentTypeError(f"expected integers in 1..65535, got {text!r}")
    return vals


def _float_list(text: str) -> list[float]:
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


def _budget_proxy(text: str) -> tuple[str, str]:
    try:
        return parse_budget_proxy(text)
    except UsageError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _budget_proxy_arg(s) -> None:
    s.add_argument("--budget-proxy", type=_budget_proxy, default=("auto", "logp"), metavar="OBSERVE:VALUE",
                   help="what the budget's value proxy observes (views: the map's own single views; fused: each "
                        "object's fused feature; auto: views where the map kept them) and values (logp: the log of "
                        "the association probability; p: the probability). Default auto:logp")


def _name_list(text: str) -> list[str]:
    vals = [x.strip() for x in str(text).split(",") if x.strip()]
    if not vals:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return vals


def _csv(values) -> str:
    return ",".join(map(str, values))


# ---------------------------------------------------------------- commands
def _length(text: str) -> float:
    if text == "all":
        return float("inf")
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected metres or 'all', got {text!r}") from None
    if not 1.0 <= v <= 1e6:
        raise argparse.ArgumentTypeError(f"must be in 1..1e6 metres or 'all', got {text!r}")
    return v


MODES = [m.value for m in LocalizationMode]
KINDS = [k.value for k in SceneKind]


def _modes(text: str) -> list[str]:
    vals = _name_list(text)
    bad = [v for v in vals if v not in MODES]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown mode {bad[0]!r}; choose from {', '.join(MODES)}")
    return vals


def cmd_scene(args) -> tuple[object, list[str]]:
    s = make_dataset(kind=args.kind, seed=args.seed, out=Path(args.out), path=Path(args.path) if args.path else None,
                     full_resolution=args.full_resolution, objects=args.objects, frames=args.frames,
                     length_m=args.length_m, start=args.start, rooms=args.rooms, variants=args.variants, layout=args.layout,
                     twin=args.twin,
                     ideal=tuple(args.ideal or ()), motion=args.motion, sensor_strength=args.sensor_strength, caption_detail=args.caption_detail,
                     overwrite=args.overwrite, body_to_camera=Path(args.body_to_camera) if args.body_to_camera else None,
                     progress=args.bars)
    return s, [f"wrote {s.kind} scene (seed {s.seed}, {s.motion}, {s.objects} objects, {s.width}x{s.height}) to {s.out}",
               *([f"  {args.path}: poses of the {s.path_frame}"] if s.path_frame else []),
               "  traversals: " + ", ".join(f"{k} ({v} frames, {s.length_m[k]:.0f} m)" for k, v in s.frames.items()),
               f"  top-down view: {s.topdown}  ({s.seconds:.1f} s)"]


def cmd_map(args):

    _, s = map_dataset(dataset=Path(args.dataset), out=Path(args.out), features=args.features, captions=args.captions, device=args.device,
                       segmenter=args.segmenter, traversal=args.traversal, seed=args.seed, with_points=args.ply,
                       overwrite=args.overwrite, profile=run_settings(args, []), progress=args.bars,
                       feature_cache=None if args.feature_cache is None else Path(args.feature_cache))
    lines = [f"mapped {s.frames} frames of '{s.traversal}' -> {s.objects} objects in {s.out} ({s.frames_per_s} frames/s)"]
    if s.recovered is not None:
        lines.append(f"  vs ground truth: recovered {100 * s.recovered:.1f}% ({s.found}/{s.observable} observable), "
                     f"spurious {100 * s.spurious:.1f}%, median centroid error {s.median_centroid_error_m:.3f} m")
    return s, lines


def cmd_compress(args):
    if args.append is not None:
        return _cmd_append(args)
    if args.map is None or args.out is None:
        raise UsageError("give a MAP and `out` (or `append` MAP with `to`)", param="map")
    if args.to is not None:
        raise UsageError("only with `append`", param="to")
    sizes = [args.quality] if args.quality is not None else args.dims
    shared = read_codec(Path(args.codec)) if args.codec else None
    settings = run_settings(args, [shared.codec.name if shared else args.method])
    _, s = compress_map(map_dir=Path(args.map), method=args.method, dims=sizes, bits=args.bits, out=Path(args.out),
                        seed=args.seed, lm=args.lm, text_codec=args.text_codec, text_model=args.text_model, profile=settings,
                        vector_code=_vector_code(args), overwrite=args.overwrite, codec=shared, budget=args.budget,
                        budget_total=args.budget_total, budget_observe=args.budget_proxy[0],
                        budget_value=args.budget_proxy[1], progress=args.bars)
    how = f"shared codec {shared.identity[:16]}" if shared else f"trained in {s.train_s:.2f} s"
    lines = [f"{s.method} container: {s.out} ({fmt_bytes(s.file_bytes)}, {s.objects} objects, {how})"]
    if s.allocation is not None:
        lines += [f"  budget {s.budget_bytes_per_object:.1f} B/object: payload {s.payload_bytes_per_object:.1f} B/object "
                  f"(vector + caption), {100 * s.value:.1f}% of the richest option's proxy value",
                  "  objects per option: " + ", ".join(f"{k}: {v}" for k, v in s.allocation.items())]
    else:
        lines.append("  payload per object (vector + caption): " + ", ".join(
            f"{c}: {b:.1f} B" for c, b in s.bytes_per_object.items()))
    return s, lines + [f"  file per object: {s.file_bytes_per_object:.1f} B (fixed {fmt_bytes(s.fixed_bytes)} of header "
                       f"and codec parameters, {s.record_overhead_bytes} B per record)"]


def _cmd_append(args):
    if args.to is None or args.codec is None or args.map is not None or args.out is not None:
        raise UsageError("grows a container: give `append` MAP, `to` C.ssrz and its shared `codec` (no MAP, no `out`)",
                         param="append")
    s = append_map(to=Path(args.to), map_dir=Path(args.append), codec=read_codec(Path(args.codec)),
                   match_radius_m=args.match_radius, lm=args.lm, text_model=args.text_model, progress=args.bars)
    return s, [f"appended to {s.out}: {s.appended} new objects, {s.updated} re-observed (updated in place), "
               f"{s.untouched} untouched; {s.objects} objects, {fmt_bytes(s.file_bytes)}, {s.bytes_per_object:.1f} "
               "B/object payload"]


def cmd_inspect(args):

    s = inspect_container(Path(args.container), captions=not args.no_captions, lm=args.lm,
                          codec=Path(args.codec) if args.codec else None, progress=args.bars)
    caps = ("; captions decoded and checked" if s.captions_verified else
            "; captions NOT decoded (--no-captions)" if s.text_codec and args.no_captions else "")
    size = f"quality {s.dims}" if s.method in IMAGE_METHODS else f"{s.dims} dims at {s.bits} bits"
    return s, [f"{s.path}: OK, {s.objects} objects, method {s.method}, {size}{caps}",
               f"  {s.bytes_per_object:.1f} B/object payload ({s.vector_bytes:.1f} vector + {s.caption_bytes:.1f} caption), "
               f"file {fmt_bytes(s.file_bytes)} = {s.file_bytes_per_object:.1f} B/object"] + \
        (["  budgeted: objects per option: " + ", ".join(f"{k}: {v}" for k, v in s.allocation.items())]
         if s.allocation is not None else []) + _caption_coder_lines(s) + _made_by_lines(s.made_by)


def _caption_coder_lines(s) -> list[str]:
    tc = s.text_codec
    if tc is None or tc in ("raw-utf8", "zlib", "brotli", "zstd"):
        return [] if tc is None else [f"  captions: {tc}"]
    if is_portable_text_codec(tc):
        return [f"  captions: portable LLMZip {tc[:24]} (exact-integer LM: decodes on any machine)"]
    kernels = f" under {s.text_codec_kernels} float kernels" if s.text_codec_kernels else ""
    return [f"  captions: float LLMZip {tc[:16]}, coded{kernels}: decodes only under the same kernels "
            "(`ssrloc recode` moves it to the portable coder)"]


def cmd_recode(args):
    s = recode_container(Path(args.container), Path(args.out), lm=args.lm, codec=Path(args.codec) if args.codec else None,
                         overwrite=args.overwrite, progress=args.bars)
    if s.already_portable:
        return s, [f"{args.container}: its captions are the portable coder's already ({s.coder[:20]}); copied to {s.out}"]
    return s, [f"{s.out}: {s.captions} captions re-coded from {s.coded_by[:20]} to the portable coder {s.coder[:20]} "
               f"(decodes on any machine); caption {s.caption_bytes_before:.2f} -> {s.caption_bytes_after:.2f} B/object, "
               f"file {fmt_bytes(s.file_bytes)}; vectors and records otherwise unchanged"]


def _made_by_lines(made_by: dict | None) -> list[str]:
    if made_by is None:
        return ["  made by: not recorded (a container of an earlier ssrloc, or of a shared codec: its .ssrc says)"]
    changed = made_by.get("changed") or {}
    return [f"  made by ssrloc {made_by.get('ssrloc')} (commit {made_by.get('commit')}), {made_by.get('kind') or 'no'} "
            f"kind profile, settings digest {made_by.get('settings_sha')}",
            "  settings changed from the kind's profile: " + ("none" if not changed else "; ".join(
                f"{sec}.{k} = {v}" for sec, vals in changed.items() for k, v in vals.items()))]


def cmd_localize(args):

    s = localize_dataset(dataset=Path(args.dataset), map_path=Path(args.map), dims=args.dims,
                         features=args.features, captions=args.captions, device=args.device, segmenter=args.segmenter,
                         traversal=args.traversal, seed=args.seed, mode=args.mode,
                         rrd=Path(args.rrd) if args.rrd else None, spawn=args.spawn,
                         traj_out=Path(args.traj_out) if args.traj_out else None, lm=args.lm, text_model=args.text_model,
                         profile=run_settings(args, []), overwrite=args.overwrite,
                         codec=Path(args.codec) if args.codec else None, progress=args.bars)
    conv = f"converged at frame {s.convergence_frame}" if s.convergence_frame >= 0 else "never converged"
    lines = [f"localized {s.frames} frames of '{s.traversal}' ({s.mode}) with {s.method}@{s.dims} "
             f"({s.bytes_per_object:.1f} B/object payload, {s.file_bytes_per_object:.1f} B/object file)",
             f"  APE RMSE {s.ape_rmse_m:.3f} m (95th percentile {s.p95_error_m:.3f} m, {s.jumps} jumps > 2 m), rotation "
             f"error {s.rot_err_deg:.2f} deg, success {100 * s.success_rate:.1f}%, {conv}",
             f"  coverage {100 * s.coverage:.1f}% (true pose inside the particles' 95 % region), updates on "
             f"{100 * s.updated:.0f}% of frames, {100 * s.unmapped:.0f}% of observations gated as unmapped, "
             f"{s.ms_per_update:.2f} ms/frame (roll/pitch from {s.tilt_source}; motion noise from {s.motion_source})"]
    if s.note:
        lines.append(f"  note: {s.note}")
    if s.trajectories:
        lines.append(f"  trajectories: {args.traj_out}.{{est,gt}}.{{tum,kitti}}")
    if s.rrd:
        lines.append(f"  rerun recording: {s.rrd} ({s.rrd_bytes_per_frame / 1024:.1f} KiB/frame; open with: rerun {s.rrd})")
    return s, lines


def _eval_lines(s) -> list[str]:
    agg = [r for r in s.rows if r["scene_seed"] == "all"]
    lines = []
    for mode in dict.fromkeys(r["mode"] for r in agg):
        lines += [f"{mode}:"] + results_table([r for r in agg if r["mode"] == mode])
    lines += [f"note: {r['mode']} {r['method']}@{r['dims']}: {r['note']}" for r in agg if r.get("note", "-") != "-"]
    if s.frontier:
        lines.append("frontier (fewest bytes/object within 10 % of the full map's APE): " + "; ".join(
            f"{f['mode']} {f['method']}: {f['payload_bytes_per_object']} B payload, {f['file_bytes_per_object']} B file"
            if f["reached"] == "yes" else f"{f['mode']} {f['method']}: not reached" for f in s.frontier))
        lines.append("fewest bytes/object with success >= 90 % of the full map's: " + "; ".join(
            f"{f['mode']} {f['method']}: {f['success90_payload_bytes_per_object']} B payload at {f['success90_at_dims']}"
            if f["success90_at_dims"] != "-" else f"{f['mode']} {f['method']}: not reached" for f in s.frontier))
    return lines


def _eval_json(s) -> dict:
    agg = [r for r in s.rows if r["scene_seed"] == "all"]
    best = {}
    for r in agg:
        key = f"{r['mode']}/{r['method']}"
        if key not in best or r["ape_rmse_m"] < best[key]["best_ape_m"]:
            best[key] = {"best_ape_m": r["ape_rmse_m"], "at_dims": r["dims"], "recall_at_1": r["recall_at_1"],
                         "success_rate": r["success_rate"]}
    return {"report_dir": s.report_dir, "seconds": s.seconds, "cells": s.cells, "caption_decodes": s.caption_decodes,
            "caption_encodes": s.caption_encodes, "runs_reused": s.reused, "artifacts": s.artifacts, "cache": s.cache, "methods": best, "frontier": s.frontier, "rrd": s.rrd,
            "paired": [p.to_json() for p in s.paired]}


def cmd_eval(args):
    if args.no_cache and args.cache:
        raise UsageError("give a cache folder or --no-cache, not both", param="cache")
    s = evaluate(out=Path(args.out), dataset=[Path(d) for d in args.dataset] or None,
                 kind=args.kind, scenes=args.scenes, scene_seed=args.scene_seed,
                 objects=args.objects, frames=args.frames, length_m=args.length_m, methods=args.methods, dims=args.dims,
                 modes=args.mode, features=args.features, captions=args.captions, device=args.device, segmenter=args.segmenter,
                 bits=args.bits, seeds=args.seeds, first_seed=args.first_seed, lm=args.lm, text_model=args.text_model,
                 profile=run_settings(args, args.methods), vector_code=_vector_code(args), overwrite=args.overwrite,
                 runner=make_runner(args.workers, args.ray),
                 codec=Path(args.codec) if args.codec else None, budgets=args.budget or [],
                 budget_proxy=":".join(args.budget_proxy), with_oracle=args.oracle,
                 cache=False if args.no_cache else args.cache, plan=args.plan, progress=args.bars)
    if args.plan:
        lines = [f"plan (nothing run): cache {s.cache}"]
        for r in s.scenes:
            what = f"{r['cached']} of {r['runs']} runs cached, {r['runs'] - r['cached']} to run" if r["prepared"] else \
                "rendered" if r["rendered"] else "to render"
            if r["unprepared"]:
                what += f"; not prepared yet (every run to run): {', '.join(r['unprepared'])}"
            if r["rendered"]:
                what += f"; {' and '.join(r['artifacts']) or 'no map or perception'} kept"
            lines.append(f"  scene {r['scene']}: {what}")
        lines.append(f"{s.cached} runs cached, {s.to_run} to run" +
                     (f", and the runs of methods not prepared yet on {s.unknown_scenes} scene(s)" if s.unknown_scenes else ""))
        return s, lines
    reused = f", {s.reused} of them re-used from the cache {s.cache}" if s.cache else ", no cache"
    if s.artifacts:
        reused += "; prepared: " + ", ".join(f"{kind}s {c['reused']} re-used / {c['made']} made"
                                             for kind, c in s.artifacts.items())
    return _eval_json(s), _eval_lines(s) + [f"report: {s.report_dir}/results.md, results.csv, frontier.csv, "
                                            f"ape_vs_bytes_*.png ({s.seconds:.0f} s, {s.cells} runs{reused})"]


def cmd_corpus(args):
    s = make_corpus(kind=args.kind, seeds=args.seeds, out=Path(args.out), objects=args.objects, frames=args.frames,
                    overwrite=args.overwrite, progress=args.bars)
    return s, [f"corpus: {len(s.maps)} {s.kind} scenes (seeds {s.seeds[0]}..{s.seeds[-1]}), {s.objects} mapped objects "
               f"in {s.out} ({s.seconds:.0f} s)"]


TRAIN_FLAGS = tuple(dict.fromkeys(f for m in METHODS.values() for f in m.train_flags))  # every method's training flags


def run_settings(args, methods: list[str]) -> Settings:
    """The one resolution step of a run (DESIGN §10): the kind profile, the `--profile` TOML over it, the flags
    over both. Each method says which flags it takes and where they go (`Method.train_flags`); a training flag no
    method of the run takes is a usage error naming the flag and the methods. Every value is checked by its
    config's own rule now, before any work (an error names the flag)."""
    overrides, flags = {}, {}

    def put(section: str, key: str, value, dest: str) -> None:
        overrides.setdefault(section, {})[key] = value
        flags[(section, key)] = dest

    if getattr(args, "particles", None) is not None:
        put("filter", "particles", args.particles, "particles")
    for dest in TRAIN_FLAGS:
        value = getattr(args, dest, None)
        if value is None:
            continue
        takers = [METHODS[m] for m in methods if m in METHODS and dest in METHODS[m].train_flags]
        if not takers:
            owners = [n for n, m in METHODS.items() if dest in m.train_flags]
            raise UsageError(f"{', '.join(methods)} {'takes' if len(methods) == 1 else 'take'} no such setting "
                             f"(a training setting of {', '.join(owners)})", param=dest)
        for m in takers:
            for key in m.train_flags[dest]:
                put(m.train_section, key, value, dest)
    settings = Settings(profile_file=getattr(args, "profile", None), overrides=overrides, flags=flags,
                        command=tuple(["ssrloc", *args.argv]))
    for kind in SceneKind:  # every value checked now, by its config's rule
        settings.resolve(kind)
    return settings


def cmd_train_codec(args):
    settings = run_settings(args, [args.method])
    fed = args.federated is not None or args.init_method is not None
    if not fed and (args.rank is not None or args.world_size is not None):
        raise UsageError("only with `init_method` (a multi-machine federated job)", param="rank")
    if args.init_method is not None and (args.rank is None or args.world_size is None or args.federated is not None):
        raise UsageError("give `rank` and `world_size` (and not `federated`, which starts local nodes)",
                         param="init_method")
    val = [Path(v) for v in args.val] if args.val else None
    if args.kind_balance and not args.per_kind:
        raise UsageError("weighs each scene kind's views alike in a per-kind fit; give --per-kind", param="kind_balance")
    if args.per_kind:
        if args.kind_balance:
            settings = settings.with_values("ssr2", kind_balance=True)
        if fed or val:
            raise UsageError("a per-kind fit trains centrally and writes one codec per kind; test each with ssr2_fleet "
                             "or eval (no --federated, --val)", param="per_kind")
        ss = train_codec_kinds(maps=[Path(m) for m in args.maps], method=args.method, dims=args.dims, bits=args.bits,
                               out=Path(args.out), seed=args.seed, text_model=args.text_model, profile=settings,
                               vector_code=_vector_code(args), overwrite=args.overwrite, progress=args.bars)
        return {"codecs": [dataclasses.asdict(x) for x in ss]}, [
            f"{x.method} codec {x.identity[:16]}: {x.out} ({fmt_bytes(x.file_bytes)}), dims {x.dims} at {x.bits} bits"
            for x in ss] + [f"  one projection fitted on {ss[0].objects} objects of {ss[0].maps} maps in "
                            f"{ss[0].train_s:.1f} s, an offset per kind; training scene seeds: "
                            + "; ".join(f"{k} {v}" for k, v in ss[0].scene_seeds.items())]
    if val:  # before training: a bad --val loses nothing
        check_validation(val, training_seeds([Path(m) for m in args.maps]))
    if fed:
        s = train_codec_federated(maps=[Path(m) for m in args.maps], world_size=args.federated or args.world_size,
                                  method=args.method, dims=args.dims, bits=args.bits, out=Path(args.out), seed=args.seed,
                                  text_model=args.text_model, profile=settings, local_epochs=args.local_epochs,
                                  init_method=args.init_method, rank=args.rank, timeout_s=args.timeout,
                                  vector_code=_vector_code(args), overwrite=args.overwrite, progress=args.bars)
        if not s.out:
            return s, [f"rank {args.rank}: done; rank 0 writes the codec"]
    else:
        s = train_codec(maps=[Path(m) for m in args.maps], method=args.method, dims=args.dims, bits=args.bits,
                        out=Path(args.out), seed=args.seed, text_model=args.text_model, profile=settings,
                        vector_code=_vector_code(args), overwrite=args.overwrite, progress=args.bars)
    s = validate_codec(s, val, args.text_model, args.bars)
    seeds = "; ".join(f"{k} {v}" for k, v in s.scene_seeds.items()) or "unknown (maps not from `ssrloc scene`)"
    return s, [f"{s.method} codec {s.identity[:16]}: {s.out} ({fmt_bytes(s.file_bytes)}), dims {s.dims} at {s.bits} bits, "
               f"fitted on {s.objects} objects of {s.maps} maps in {s.train_s:.1f} s", f"  training scene seeds: {seeds}"] + (
        [f"  validation R@1 (seeds {s.val_seeds}): " + ", ".join(f"{c} dims {r:.3f}" for c, r in s.recall_at_1_val_by_dims.items())]
        if s.recall_at_1_val is not None else [])


def _qualities(text: str) -> dict[str, list[int]]:
    """jpeg:5,15,40;jp2:22,30 -> {"jpeg": [5, 15, 40], "jp2": [22, 30]}."""
    out = {}
    for part in (p for p in str(text).split(";") if p.strip()):
        name, _, vals = part.partition(":")
        if name.strip() not in IMAGE_METHODS or not vals:
            raise argparse.ArgumentTypeError(f"expected METHOD:Q,Q;... with METHOD one of {', '.join(IMAGE_METHODS)}, "
                                             f"got {text!r}")
        out[name.strip()] = _int_list(vals)
    return out


def cmd_vpr(args):
    s = run_vpr(dataset=Path(args.dataset), out=Path(args.out), features=args.features, captions=args.captions,
                methods=args.methods, dims=args.dims, bits=args.bits, qualities=args.qualities, stride=args.stride,
                split=args.split, lm=args.lm, text_codec=args.text_codec, text_model=args.text_model, seed=args.seed,
                profile=run_settings(args, args.methods), vector_code=_vector_code(args), device=args.device,
                overwrite=args.overwrite, progress=args.bars)
    best = {}
    for r in s.rows:
        best.setdefault(r["method"], r)
    lines = [f"{s.dataset}: {s.database} database images, {s.queries} queries "
             f"({s.queries_without_positive} without a positive) in {s.seconds:.0f} s -> {s.out}/results.md"]
    lines += [f"  {r['method']:18s} {str(r['dims'] if r['quality'] == '-' else 'q' + str(r['quality'])):>6s} "
              f"{r['bytes_per_element'] / 1000:9.3f} KB  R@1 {r['recall_at_1']:.3f}  mAP@{r['k']} {r['map_at_k']:.3f}" for r in s.rows]
    return s, lines


def cmd_regime(args):
    s = run_regime(kind=args.kind, out=Path(args.out), strengths=args.strength, details=args.detail, bits_list=args.bits,
                   scenes=args.scenes, scene_seed=args.scene_seed, methods=args.methods, dims=args.dims,
                   backbones=args.backbones or [], objects=args.objects, frames=args.frames, lm=args.lm,
                   text_model=args.text_model, focus=args.focus, overwrite=args.overwrite,
                   profile=run_settings(args, args.methods), progress=args.bars)
    lines = [f"regime: {len(s.rows) // max(1, len(args.methods))} cells x {len(args.methods)} methods in {s.seconds:.0f} s "
             f"-> {s.out}/regime.csv, regime.png"]
    for r in s.rows:
        if r["method"] == args.focus:
            lines.append(f"  strength {r['sensor_strength']:g} {r['caption_detail']:10s} {r['bits']:2d} bit: teacher R@1 "
                         f"{r['teacher_r1']:.3f}, caption R@1 {r['caption_r1']:.3f}; fewest bytes to 90 %: "
                         f"{r['winner']} ({args.focus} / best other {r['ssr_bytes_ratio']})")
    return s, lines


def cmd_settings(args):
    settings = Settings(profile_file=args.profile, command=tuple(["ssrloc", *args.argv]))
    rec = settings.record(args.kind)
    lines = [f"# {args.kind}: built-in profile" + (f" + {args.profile}" if args.profile else "") +
             " (flags of a command override these)"]
    for section, values in rec["resolved"].items():
        lines.append(f"[{args.kind}.{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items() if v is not None]
        lines += [f"# {k}: unset" for k, v in values.items() if v is None]
    return rec, lines


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def cmd_demo(args):
    t0 = time.perf_counter()
    out = Path(args.out)
    if args.quick:
        methods, dims, seeds, particles, objects = list(DEFAULTS.quick_methods), [8, 32], 1, 1000, args.objects or 40
    else:
        methods, dims, seeds, particles, objects = (list(DEFAULTS.demo_methods), list(DEFAULTS.dims), DEFAULTS.seeds,
                                                    None, args.objects)
    with atomic_output(out, what="--out", overwrite=args.overwrite, folder=True) as tmp:
        make_dataset(kind="replica", seed=args.seed, out=tmp / "dataset", objects=objects, frames=args.frames,
                     progress=args.bars)
        s = evaluate(dataset=tmp / "dataset", out=tmp / "report", methods=methods, dims=dims, seeds=seeds,
                     modes=args.mode, particles=particles, rrd_for=(methods[1], dims[0], args.mode[0]),
                     profile=Settings(command=tuple(["ssrloc", *args.argv])),
                     runner=make_runner(args.workers, None), progress=args.bars)
    secs = time.perf_counter() - t0
    s.report_dir = str(out / "report")
    s.rrd = str(out / "report" / Path(s.rrd).name) if s.rrd else None
    summary = dict(_eval_json(s), seconds=round(secs, 1))
    return summary, ([f"demo: replica scene (seed {args.seed}, {s.maps[0].objects} mapped objects) in {out / 'dataset'}"]
                     + _eval_lines(s) + [f"report: {out / 'report'}/results.md, results.csv, ape_vs_bytes_*.png",
                                         f"rerun recording: {s.rrd}  (open with: rerun {s.rrd})", f"done in {secs:.0f} s"])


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
    sp.add_argument("--features", default=DEFAULTS.features, help="image features: sim | efficientnet-lite0 | efficientnet-lite1 | efficientnet-lite2 | hf:<id or path>")
    sp.add_argument("--captions", default=DEFAULTS.captions,
                    help="captioner: sim (simulated scenes) | none (no captions: image-only methods) | hf:<id or path>")
    sp.add_argument("--segmenter", default=DEFAULTS.segmenter, choices=list(SEGMENTERS),
                    help="sim: a detector with scene.json's error rates over the instance masks; gt: the masks as they "
                         "are; geometric: planes + DBSCAN on depth; auto: sim for generated data, else gt or geometric")
    sp.add_argument("--traversal", default=None,
                    help="traversal name (default: map -> the first, localize/eval -> the second, or the first)")
    _profile_arg(sp)
    sp.add_argument("--device", default=DEFAULTS.device,
                    help="torch device of the pixel backends: cpu | cuda | cuda:N (LLMZip always codes on the CPU)")


def _profile_arg(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--profile", type=Path, default=None,
                    help="TOML file overriding the per-kind settings ([KIND.SECTION] tables; `ssrloc settings --kind K` "
                         "prints them); flags override it")


def _vector_code(args) -> str:
    return "fixed" if args.fixed_length else DEFAULT_VECTOR_CODE


def _ssr_args(sp: argparse.ArgumentParser) -> None:
    """SSR's training settings (checked by SSRConfig's rules; unset: the kind profile's, or SSRConfig's defaults)."""
    sp.add_argument("--fixed-length", action="store_true",
                    help="store vectors at a fixed bits per coefficient (default: entropy-coded, never longer)")
    _train_args(sp)


def _train_args(sp: argparse.ArgumentParser) -> None:
    """The methods' training flags (Method.train_flags; unset: the kind profile's, as the TOML leaves it)."""
    d = SSRConfig()
    sp.add_argument("--tau", type=float, default=None,
                    help=f"SSR: teacher and student softmax temperature; ssr2: its τ (default: the kind profile's; "
                         f"SSR {d.tau_teacher}, ssr2 on rooms {SSR2Config(tau=0.5).tau}, elsewhere {SSR2Config().tau})")
    sp.add_argument("--text-weight", type=float, default=None,
                    help=f"SSR: share of the similarity from the caption (default {d.text_weight})")
    sp.add_argument("--kl", default=None, choices=["forward", "reverse"],
                    help=f"SSR: KL(teacher||student) (forward) or KL(student||teacher) (reverse, the paper's) (default {d.kl})")
    sp.add_argument("--epochs", type=_int_in(1, 100000), default=None,
                    help=f"training epochs of SSR and ssr2 (default: the kind profile's; SSR {d.epochs}, ssr2 {SSR2Config().epochs})")
    sp.add_argument("--noise", type=float, default=None,
                    help=f"SSR: feature-noise augmentation (relative norm) (default {d.noise})")


def _scene_size(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--objects", type=_int_in(1, 5000), default=None,
                    help="objects per generated scene (replica 90, apartment 150, building 300; demo --quick 40)")
    sp.add_argument("--frames", type=_int_in(4, 100_000), default=None, help="frames of each map traversal")


def _models(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--lm", default=DEFAULTS.lm, help="LLMZip language model: smollm2 (offline) | transformers id or path")
    sp.add_argument("--text-model", default=DEFAULTS.text_model,
                    help="caption embedder: all-minilm-l6-v2 (offline) | sentence-transformers id or path")


def build_parser() -> argparse.ArgumentParser:
    fmt = _DefaultsFormatter
    p = _Parser(prog="ssrloc", formatter_class=fmt,
                                description="Object-centric Monte-Carlo localization with text-aided map compression (SSR).")
    p.add_argument("--version", action="version", version=f"ssrloc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    s = _common(sub.add_parser("scene", help="generate a dataset in the standard layouts", formatter_class=fmt),
                "scene seed (layout, objects, paths, sensor noise)")
    s.add_argument("--kind", required=True, choices=KINDS, help="scene kind")
    s.add_argument("--path", default=None, help="KITTI poses, Replica traj.txt or TUM file to build the scene around "
                                                "(the camera's poses: x right, y down, z forward; see --body-to-camera)")
    s.add_argument("--body-to-camera", default=None, metavar="EXTRINSIC",
                   help="with --path: its poses are a rig body's (a MAV's IMU, a robot base), and this file gives "
                        "body_from_camera: 16 numbers (a row-major 4x4) or a EuRoC sensor.yaml (T_BS)")
    s.add_argument("--out", required=True, help="dataset folder to write")
    s.add_argument("--objects", type=_int_in(1, 5000), default=None,
                   help="objects (replica: 90, apartment: 150, building: 300)")
    s.add_argument("--rooms", type=_int_in(2, 16), default=None,
                   help="rooms of an apartment (the first two twins; 2..8, default 3) or of a building (near-identical "
                        "rooms; 6)")
    s.add_argument("--variants", type=_int_in(0, 20), default=None,
                   help="building: objects that make each room its own (one recoloured, the rest added; default 2)")
    s.add_argument("--layout", choices=["corridor", "row"], default=None,
                   help="building: rooms off one corridor, the query starting inside a room drawn per scene (corridor, "
                        "the default), or in a row, each opening into the next, the query starting in the last (row)")
    s.add_argument("--twin", choices=["mirror", "rotate"], default="mirror",
                   help="apartment: the second room is the first mirrored (the layout still differs) or rotated by "
                        "180 degrees (congruent layouts: geometry cannot tell them apart)")
    s.add_argument("--frames", type=_int_in(4, 100_000), default=None,
                   help="frames of the map traversal (kitti: instead of --length-m)")
    s.add_argument("--length-m", type=_length, default=None, help="kitti: metres of KITTI 00 from --start (default 500), or 'all'")
    s.add_argument("--start", type=_int_in(0, 4500), default=0, help="kitti: first KITTI 00 pose of the window")
    s.add_argument("--ideal", type=_name_list, default=None,
                   help="sensor parts to make ideal (ablation): odometry,gravity,depth,detector or all")
    s.add_argument("--sensor-strength", type=float, default=1.0,
                   help="sim features: instance-signal strength (1: calibrated to efficientnet-lite0; larger: a more "
                        "discriminative backbone)")
    s.add_argument("--caption-detail", default="attributes", choices=list(CAPTION_DETAILS),
                   help="sim captions: what they say (class only ... spatial relations to the nearest neighbour)")
    s.add_argument("--motion", default="walk", choices=list(MOTIONS),
                   help="indoor camera motion: walk (10 Hz, ~1 m/s) or handheld (30 Hz, slow, pausing, turning in place)")
    s.add_argument("--full-resolution", action="store_true", help="render at the real cameras' resolution")
    s.set_defaults(func=cmd_scene)

    s = _common(sub.add_parser("map", help="build an object map from a dataset's map traversal", formatter_class=fmt),
                "seed of the simulated sensors")
    s.add_argument("dataset", help="dataset folder (ssrloc scene output, a Replica scene, a KITTI odometry root)")
    _backends(s)
    s.add_argument("--out", required=True, help="object map folder to write")
    s.add_argument("--ply", action="store_true", help="also write points/<id>.ply per object")
    s.add_argument("--feature-cache", default=None, metavar="DIR",
                   help="keep the CNN features here by (frame, boxes, backbone identity): mapping the same frames "
                        "again reads them (default: $SSRLOC_CACHE/features, else none)")
    s.set_defaults(func=cmd_map)

    s = _common(sub.add_parser("compress", help="compress an object map into a .ssrz container", formatter_class=fmt),
                "seed of the codec's training")
    s.add_argument("map", nargs="?", default=None, help="object map folder (ssrloc map output)")
    s.add_argument("--method", default=DEFAULTS.method, choices=list(METHODS), help="compression method")
    s.add_argument("--dims", type=_int_list, default=list(DEFAULTS.dims), help="vector sizes (nested methods: all at once)")
    s.add_argument("--quality", type=_int_in(1, 100), default=None,
                   help="jpeg: JPEG quality 1..100; jp2: target PSNR in dB; hyperprior: learned-codec level 1..6 "
                        "(image methods, instead of --dims)")
    s.add_argument("--bits", type=int, default=DEFAULTS.bits, choices=list(BITS), help="bits per vector dimension")
    s.add_argument("--out", default=None, help=".ssrz container to write")
    s.add_argument("--text-codec", default=DEFAULTS.text_codec, choices=list(TEXT_CODECS),
                   help="caption codec: llmzip (portable: decodes on any machine), llmzip-float (the float coder of "
                        "earlier containers: decodes only under the same float kernels), or a reference codec")
    s.add_argument("--append", default=None, metavar="MAP",
                   help="grow the shared-codec container --to by this map's objects (re-observed ones updated in place)")
    s.add_argument("--to", default=None, help="with --append: the .ssrz container to grow (replaced atomically)")
    s.add_argument("--match-radius", type=float, default=0.5,
                   help="with --append: an object this close to a record's centroid (m) is a re-observation of it")
    s.add_argument("--budget", type=float, default=None, metavar="B",
                   help="mean payload bytes per object (vector + caption): each object gets the size among --dims, and "
                        "its caption or not, that the budget buys it (nested methods)")
    s.add_argument("--budget-total", type=float, default=None, metavar="B",
                   help="as --budget, in payload bytes for the whole map")
    _budget_proxy_arg(s)
    _models(s)
    _ssr_args(s)
    s.add_argument("--codec", default=None, help="a shared .ssrc codec (train-codec) instead of fitting on this map: method, dims and bits are its own; the container references it and carries no weights")
    _profile_arg(s)
    s.set_defaults(func=cmd_compress)

    s = _common(sub.add_parser("corpus", help="generate and map a training corpus of scenes (for train-codec)",
                               formatter_class=fmt))
    s.add_argument("--kind", required=True, choices=KINDS, help="scene kind")
    s.add_argument("--seeds", type=_seed_range, required=True, help="scene seeds A..B (inclusive) or A,B,C")
    s.add_argument("--out", required=True, help="corpus folder to write (<kind>-<seed>/{dataset,map}, corpus.json)")
    _scene_size(s)
    s.set_defaults(func=cmd_corpus)

    s = _common(sub.add_parser("train-codec", help="fit one vector codec on many maps: a shared .ssrc file",
                               formatter_class=fmt))
    s.add_argument("--maps", nargs="+", required=True, help="map folders or corpus folders")
    s.add_argument("--method", default=DEFAULTS.method, choices=[n for n, m in METHODS.items() if m.shareable],
                   help="vector method")
    s.add_argument("--dims", type=_int_list, default=list(DEFAULTS.dims), help="vector sizes")
    s.add_argument("--bits", type=int, default=DEFAULTS.bits, choices=list(BITS), help="bits per vector dimension")
    s.add_argument("--out", required=True, help=".ssrc codec file to write")
    s.add_argument("--text-model", default=DEFAULTS.text_model, help="caption embedder (methods that use captions)")
    _ssr_args(s)
    s.add_argument("--val", nargs="+", default=None, help="validation corpus folders (not training scenes): "
                                                          "recall_at_1_val of the codec on their query traversals")
    s.add_argument("--federated", type=_int_in(1, 64), default=None, metavar="N",
                   help="SSR-FL: N local worker processes (torch.distributed, gloo), maps split round-robin, FedAvg")
    s.add_argument("--local-epochs", type=_int_in(1, 100000), default=1, help="SSR-FL: epochs on each node between averagings")
    s.add_argument("--init-method", default=None, help="SSR-FL across machines: tcp://HOST:PORT of rank 0 (with --rank, --world-size)")
    s.add_argument("--rank", type=_int_in(0, 1023), default=None, help="SSR-FL across machines: this node's rank")
    s.add_argument("--world-size", type=_int_in(1, 1024), default=None, help="SSR-FL across machines: number of nodes")
    s.add_argument("--timeout", type=float, default=300.0, help="SSR-FL: seconds to wait for a peer before giving up")
    s.add_argument("--per-kind", action="store_true",
                   help="ssr2 across scene kinds: one projection from a kind-conditioned start, an offset per kind; "
                        "writes OUT's stem + .KIND.ssrc for each kind the maps hold")
    s.add_argument("--kind-balance", action="store_true",
                   help="with --per-kind: each kind's views weigh the same in the loss and the epoch's choice")
    _profile_arg(s)
    s.set_defaults(func=cmd_train_codec)

    s = _common(sub.add_parser("inspect", help="validate and summarise a .ssrz container", formatter_class=fmt))
    s.add_argument("container", help=".ssrz container")
    s.add_argument("--no-captions", action="store_true",
                   help="skip decoding the caption streams (no LM load; their record CRCs are still checked)")
    s.add_argument("--lm", default=DEFAULTS.lm, help="language model of the LLMZip captions")
    s.add_argument("--codec", default=None, help="the .ssrc file of a container that references a shared codec")
    s.set_defaults(func=cmd_inspect)

    s = _common(sub.add_parser("recode", help="re-code a container's captions with the portable LLMZip coder",
                                formatter_class=fmt))
    s.add_argument("container", help=".ssrz container (its captions decoded by the coder that wrote them)")
    s.add_argument("--out", required=True, help="the re-coded .ssrz (never the input)")
    s.add_argument("--lm", default=DEFAULTS.lm, help="language model of the LLMZip captions")
    s.add_argument("--codec", default=None, help="the .ssrc file of a container that references a shared codec")
    s.set_defaults(func=cmd_recode)

    s = _common(sub.add_parser("localize", help="run MCL on a query traversal against a container", formatter_class=fmt),
                "filter seed")
    s.add_argument("dataset", help="dataset folder")
    _backends(s)
    s.add_argument("--map", required=True, help=".ssrz container to localize against")
    s.add_argument("--dims", type=_int_in(1, 65535), default=None, help="prefix size to decode (nested methods; default: stored)")
    s.add_argument("--particles", type=_int_in(1, int(MCL_RULES["particles"].hi)), default=None,
                   help=f"particles (default: the kind profile's filter.particles, {MCLConfig.particles} unless a --profile says)")
    s.add_argument("--mode", default=DEFAULTS.mode, choices=MODES,
                   help="tracking: start at the true pose; global: no initial pose; kidnapped: carried away unseen")
    s.add_argument("--global", dest="mode", action="store_const", const="global", help="alias of --mode global")
    s.add_argument("--rrd", default=None, help="write a rerun recording here")
    s.add_argument("--spawn", action="store_true", help="stream to a spawned rerun viewer")
    s.add_argument("--traj-out", default=None, help="write PREFIX.{est,gt}.{tum,kitti} (evo_ape reproduces the APE)")
    _models(s)
    s.add_argument("--codec", default=None, help="the .ssrc file of a container that references a shared codec")
    s.set_defaults(func=cmd_localize)

    s = _common(sub.add_parser("eval", help="sweep methods x dims x modes x seeds (x scenes): APE vs bytes per object",
                               formatter_class=fmt))
    s.add_argument("dataset", nargs="*", default=[], help="dataset folders, each a scene (or generate scenes with --kind)")
    s.add_argument("--kind", choices=KINDS, default=None,
                   help="generate --scenes scenes of this kind instead of a DATASET")
    s.add_argument("--scenes", type=_int_in(1, 1000), default=DEFAULTS.scenes, help="scene seeds (with --kind)")
    s.add_argument("--scene-seed", type=_int_in(0, 2**31), default=0, help="first scene seed (with --kind)")
    s.add_argument("--objects", type=_int_in(1, 5000), default=None, help="objects per generated scene (with --kind)")
    s.add_argument("--frames", type=_int_in(4, 100_000), default=None, help="map-traversal frames (with --kind)")
    s.add_argument("--length-m", type=_length, default=None, help="kitti window metres or 'all' (with --kind)")
    s.add_argument("--mode", type=_modes, default=[DEFAULTS.mode], help="modes, comma-separated: tracking,global,kidnapped")
    s.add_argument("--global", dest="mode", action="store_const", const=["global"], help="alias of --mode global")
    s.add_argument("--budget", type=_float_list, default=None, metavar="LIST",
                   help="mean payload bytes per object, comma-separated: a budgeted row (dims b<B>) per nested method "
                        "and budget, paired against the method's best uniform row that spends no more")
    _budget_proxy_arg(s)
    s.add_argument("--workers", type=_int_in(1, 256), default=1, help="worker processes for the localization runs")
    s.add_argument("--ray", default=None, help="run the localization runs as Ray tasks: auto (a running cluster, else local) or ADDRESS")
    s.add_argument("--cache", default=None, metavar="DIR",
                   help="keep finished runs and generated scenes here, by digest of what made them: the same command "
                        "after a kill runs only what is missing, an extended one re-uses what it can (default: "
                        "$SSRLOC_CACHE, else OUT.cache beside --out)")
    s.add_argument("--no-cache", action="store_true", help="no cache: every run runs")
    s.add_argument("--plan", action="store_true", help="run nothing: say per scene what is cached and what would run")
    _backends(s)
    s.add_argument("--methods", type=_name_list, default=list(DEFAULTS.methods), help="methods, comma-separated: " + _csv(METHODS))
    s.add_argument("--dims", type=_int_list, default=list(DEFAULTS.dims), help="vector sizes")
    s.add_argument("--bits", type=int, default=DEFAULTS.bits, choices=list(BITS), help="bits per vector dimension")
    s.add_argument("--seeds", type=_int_in(1, 1000), default=DEFAULTS.seeds, help="filter seeds per (scene, method, dims, mode)")
    s.add_argument("--first-seed", type=_int_in(0, 10**6), default=0,
                   help="the first filter seed (runs use FIRST .. FIRST + SEEDS - 1): a second, disjoint draw of filters")
    s.add_argument("--particles", type=_int_in(1, int(MCL_RULES["particles"].hi)), default=None,
                   help=f"particles (default: the kind profile's filter.particles, {MCLConfig.particles} unless a --profile says)")
    s.add_argument("--out", required=True, help="report folder to write")
    _models(s)
    _ssr_args(s)
    s.add_argument("--codec", default=None, help="a shared .ssrc codec, evaluated beside the per-map fits (rows 'METHOD:shared'); refused on its training seeds")
    s.add_argument("--oracle", action="store_true",
                   help="add the oracle control: association by ground-truth instance id (the ideal descriptor, the "
                        "most any codec could give the filter; needs ground-truth ids: simulated scenes)")
    s.set_defaults(func=cmd_eval)

    s = _common(sub.add_parser("vpr", help="place recognition / image retrieval: codecs vs bytes per image",
                               formatter_class=fmt))
    s.add_argument("dataset", help="an ssrloc/Replica/KITTI dataset (map vs query traversal), or a Pittsburgh30k, "
                                   "Tokyo 24/7, DeepFashion In-Shop or Stanford Online Products folder")
    s.add_argument("--out", required=True, help="report folder to write")
    s.add_argument("--features", default="efficientnet-lite0",
                   help="per-image features: efficientnet-lite0 | efficientnet-lite1 | efficientnet-lite2 | hf:<id or path>")
    s.add_argument("--captions", default=DEFAULTS.captions, help="per-image captions: sim (simulated scenes) | hf:<id or path> | none")
    s.add_argument("--methods", type=_name_list, default=list(DEFAULTS.vpr_methods), help="methods, comma-separated: " + _csv(METHODS))
    s.add_argument("--dims", type=_int_list, default=list(DEFAULTS.dims), help="vector sizes")
    s.add_argument("--bits", type=int, default=DEFAULTS.bits, choices=list(BITS), help="bits per vector dimension")
    s.add_argument("--qualities", type=_qualities, default=None,
                   help="image codec levels, e.g. 'jpeg:5,15,40,80;jp2:22,26,30,36;hyperprior:1,2,4,6' (JPEG "
                        "quality; JPEG 2000 PSNR dB; learned-codec level)")
    s.add_argument("--stride", type=_int_in(1, 1000), default=2, help="every N-th frame of a simulated traversal")
    s.add_argument("--split", default="test", choices=["train", "val", "test"], help="Pittsburgh .mat / SoP list split")
    s.add_argument("--text-codec", default=DEFAULTS.text_codec, choices=list(TEXT_CODECS),
                   help="how the captions are stored (their bytes count in the payload)")
    s.add_argument("--device", default=DEFAULTS.device, help="torch device of the pixel backends: cpu | cuda | cuda:N")
    _models(s)
    _ssr_args(s)
    _profile_arg(s)
    s.set_defaults(func=cmd_vpr)

    s = _common(sub.add_parser("regime", help="when does text-aided compression pay: strength x detail x bits",
                               formatter_class=fmt))
    s.add_argument("--kind", required=True, choices=KINDS, help="scene kind")
    s.add_argument("--strength", type=_float_list, default=[0.5, 1.0, 2.0, 4.0],
                   help="sim sensor instance-signal strengths (1: efficientnet-lite0)")
    s.add_argument("--detail", type=_name_list, default=["class", "attributes", "relations"],
                   help="sim caption detail levels: " + _csv(CAPTION_DETAILS))
    s.add_argument("--bits", type=_int_list, default=[32, 8], help="bits per vector dimension, comma-separated")
    s.add_argument("--scenes", type=_int_in(1, 100), default=2, help="scene seeds")
    s.add_argument("--scene-seed", type=_int_in(0, 2**31), default=0, help="first scene seed")
    s.add_argument("--methods", type=_name_list, default=["ssr", "pca-image", "pca-image+llmzip"], help="vector methods")
    s.add_argument("--focus", default=REGIME_FOCUS,
                   help="the method whose bytes to 90 %% over the best other method's each cell reports (one of --methods)")
    s.add_argument("--dims", type=_int_list, default=[2, 4, 8, 16, 32, 64, 128, 256], help="vector sizes swept")
    s.add_argument("--backbones", type=_name_list, default=None,
                   help="real feature backbones to place on the diagram, e.g. efficientnet-lite0,efficientnet-lite1")
    _scene_size(s)
    s.add_argument("--out", required=True, help="report folder to write (regime.csv, regime.png)")
    _models(s)
    _train_args(s)
    _profile_arg(s)
    s.set_defaults(func=cmd_regime)

    s = sub.add_parser("settings", help="print the resolved settings of a scene kind (kind profile <- --profile TOML)",
                       formatter_class=fmt)
    s.add_argument("--kind", required=True, choices=KINDS, help="scene kind")
    s.add_argument("--profile", type=Path, default=None, help="TOML file overriding the per-kind settings")
    s.add_argument("--json", action="store_true", help="print one JSON object (the resolved settings) as the last line")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.add_argument("--debug", action="store_true", help="show a traceback on error")
    s.set_defaults(func=cmd_settings)

    s = _common(sub.add_parser("demo", help="scene -> map -> compress -> localize -> report, offline defaults",
                               formatter_class=fmt), "scene seed")
    s.add_argument("--out", default="ssrloc-demo", help="folder for the dataset and the report")
    s.add_argument("--quick", action="store_true", help="a 40-object room, two methods, two sizes, one seed")
    _scene_size(s)
    s.add_argument("--mode", type=_modes, default=[DEFAULTS.mode], help="modes, comma-separated: tracking,global,kidnapped")
    s.add_argument("--workers", type=_int_in(1, 256), default=1, help="worker processes for the localization runs")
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


def _flags(parser: argparse.ArgumentParser, command: str) -> dict[str, str]:
    """Library parameter names -> the command's flags (`dims` -> `--dims`), from the parser itself."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    out = {}
    for action in sub._actions:
        if action.option_strings:
            out.setdefault(action.dest, max(action.option_strings, key=len))
        elif action.dest not in ("help",):
            out.setdefault(action.dest, action.dest.upper())
    return out


def error_line(e: SsrlocError, flags: dict[str, str]) -> str:
    """An error as the command line's user reads it: its parameter shown as the flag they typed, and any
    `name` it mentions as that name's flag. Parameters the command has no flag for keep their name."""
    msg = re.sub(r"`([a-z_]+)`", lambda m: flags.get(m.group(1), m.group(1)), e.message if e.param else str(e))
    return f"{flags.get(e.param, e.param)}: {msg}" if e.param else msg


def main(argv: list[str] | None = None) -> int:
    try:
        load_plugins()  # methods other packages declare (entry points `ssrloc.methods`): before the parser lists them
    except UsageError as e:
        print(f"ssrloc: error: {e}", file=sys.stderr)
        return 2
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv
    flags = _flags(parser, args.command)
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
            print(f"{prog}: error: {error_line(e, flags)}", file=sys.stderr)
            return 2
        if isinstance(e, SsrlocError):
            msg = error_line(e, flags)
        elif isinstance(e, OSError):
            msg = f"{e.filename + ': ' if getattr(e, 'filename', None) else ''}{e.strerror or e}"
        elif isinstance(e, MemoryError):
            msg = "out of memory (try fewer particles, frames or objects)"
        else:
            msg = f"internal error ({type(e).__name__}: {str(e)[:200]}); rerun with --debug and report it"
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 1
    args.bars.close()
    try:
        emit(args.json, summary, lines)
    except BrokenPipeError:  # `ssrloc ... | head`: the reader left; the outputs are written, nothing to report
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


if __name__ == "__main__":
    sys.exit(main())
