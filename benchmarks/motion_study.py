"""Per scene: does the map ever make the odometry worse? Unseen scene seeds (never the validation seeds 100..),
each rendered, mapped and localized with the kind's profile: mapping spurious / recovered, then in tracking
(`--filter-seeds` seeds) dead reckoning, the full map and optionally SSR at `--ssr-dims`: APE, its ratio to
dead reckoning, p95, estimate jumps > 2 m, the kidnap detector's re-seeds (in tracking each a false alarm) and
coverage. One row per scene, then the checks of issue 23
(full <= 0.5 x dead reckoning on every walked scene, <= dead reckoning + 0.05 m on handheld paths, no jump,
coverage >= 0.9, spurious <= 0.15) and of issue 51 on real paths (updates on >= 5 % of frames, <= 50 % of the
observations gated as unmapped; with --global, global success >= 0.8).

    python benchmarks/motion_study.py --scenes replica:walk:3 ... kitti:walk:3 ... replica:handheld:3 \
        [--path tum=../shared/data/tum_fr2_desk_orb.txt] --work /tmp/motion
    python benchmarks/motion_study.py --scenes replica:euroc:3 ... --global \
        --path euroc=scenes/data/euroc_v101_gt.txt@scenes/data/euroc_cam0_sensor.yaml   # FILE@EXTRINSIC: body poses
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dataclasses import replace

import numpy as np

from ssrloc.compression import REFERENCE, from_bytes, load_text_embedder
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.localize import decode_map, open_query, perceive_query, run_localization
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.mcl import MCLConfig


def scene(spec: str, work: Path, paths: dict[str, Path]):
    kind, motion, seed, *rest = spec.split(":")
    root = work / spec.replace(":", "-")
    if not (root / "dataset" / "scene.json").is_file():
        if motion in paths:
            file, _, extrinsic = str(paths[motion]).partition("@")
            how = {"path": Path(file), "body_to_camera": Path(extrinsic) if extrinsic else None}
        elif motion.startswith("k00@"):  # a window of the real KITTI 00 drive from this pose, rest[0] metres long
            how = {"start": int(motion[4:]), "length_m": float(rest[0]) if rest else None}
        else:
            how = {"motion": motion, "frames": int(rest[0]) if rest else None}
        make_dataset(kind=kind, seed=int(seed), out=root / "dataset", overwrite=True, **how)
    omap, summary = map_dataset(dataset=root / "dataset", out=root / "map", overwrite=True)
    return root, omap, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", required=True,
                    help="KIND:MOTION:SEED[:FRAMES] (MOTION: walk, handheld, a --path name, or for kitti k00@START: the "
                         "KITTI 00 window from pose START, FRAMES then its metres; FRAMES: map frames)")
    ap.add_argument("--path", nargs="*", default=[], help="NAME=FILE: a real trajectory used as MOTION NAME")
    ap.add_argument("--filter-seeds", type=int, default=2)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--ssr-dims", type=int, default=0, help="also SSR at this size (0: off)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/motion"))
    ap.add_argument("--global", dest="glob", action="store_true", help="also global mode (one run per filter seed)")
    ap.add_argument("--before", default="", metavar="KEY=VALUE,...",
                    help="also the full map under the kind's filter with these fields replaced (paired, same seeds): "
                         "e.g. motion_scale=none,obs_weight=1 for the settings before issue 51")
    a = ap.parse_args()
    paths = {k: Path(v) for k, v in (p.split("=", 1) for p in a.path)}
    before = {k: None if v == "none" else type(getattr(MCLConfig(), k) or 0.0)(float(v))
              for k, v in (kv.split("=", 1) for kv in a.before.split(",") if kv)}
    embedder = load_text_embedder() if a.ssr_dims else None
    fails: list[str] = []
    print(f"{'scene':24s} {'obj':>4s} {'spur':>5s} {'recov':>5s} {'DR':>6s} {'full':>6s} {'ratio':>5s} {'p95':>6s} "
          f"{'jumps':>5s} {'reseed':>6s} {'cover':>5s} {'upd':>5s} {'unmap':>5s}" + (f" {'ssr':>6s} {'ratio':>5s}" if a.ssr_dims else "")
          + (f" {'glob':>5s} {'gAPE':>6s}" if a.glob else "")
          + (f" {'b:full':>6s} {'b:cov':>5s}" + (f" {'b:glob':>6s}" if a.glob else "") if before else "") + "   s", flush=True)
    for spec in a.scenes:
        t0 = time.perf_counter()
        root, omap, ms = scene(spec, a.work, paths)
        ds, seq, prof = open_query(root / "dataset", None)
        per = perceive_query(ds, seq, prof, embedder=embedder)
        perceived_profile = per.profile
        maps = {"full": decode_map(from_bytes(compress_map(object_map=omap, method=REFERENCE)[0]))}
        if a.ssr_dims:
            maps["ssr"] = decode_map(from_bytes(compress_map(object_map=omap, method="ssr", dims=[a.ssr_dims],
                                                             text_codec="raw")[0]))

        results = {}

        def runs(dec, observe=True, mode="tracking", key=None, prof=prof):
            per.profile = prof
            out = [run_localization(per, dec, particles=a.particles, seed=s, mode=mode, observe=observe)
                   for s in range(a.filter_seeds)]
            per.profile = perceived_profile
            if key:
                results[key] = out
            return [r.metrics for r in out]

        dr = float(np.mean([m.ape_rmse_m for m in runs(maps["full"], observe=False)]))
        res = {k: runs(v, key=k) for k, v in maps.items()}
        f = res["full"]
        n_obs = max(sum(len(per.observations[i]) for i in r.frames) for r in results["full"])
        upd = float(np.mean([r.updated.mean() for r in results["full"]]))
        unm = float(np.mean([r.gated.sum() / max(n_obs, 1) for r in results["full"]]))
        ape = float(np.mean([m.ape_rmse_m for m in f]))
        jumps, cov, p95 = sum(m.jumps for m in f), min(m.coverage for m in f), max(m.p95_m for m in f)
        reseeds = sum(r.reseeds for r in results["full"])  # the kidnap detector in tracking: each one a false alarm
        line = (f"{spec:24s} {len(omap):4d} {ms.spurious:5.3f} {ms.recovered:5.3f} {dr:6.3f} {ape:6.3f} {ape / dr:5.2f} "
                f"{p95:6.3f} {jumps:5d} {reseeds:6d} {cov:5.2f} {upd:5.3f} {unm:5.3f}")
        if a.ssr_dims:
            sa = float(np.mean([m.ape_rmse_m for m in res["ssr"]]))
            line += f" {sa:6.3f} {sa / dr:5.2f}"
        if a.glob:
            g = runs(maps["full"], mode="global")
            gs, ga = float(np.mean([m.success_rate for m in g])), float(np.mean([m.ape_rmse_m for m in g]))
            line += f" {gs:5.3f} {ga:6.3f}"
        if before:
            old = replace(prof, filter=replace(prof.filter, **before))
            b = runs(maps["full"], prof=old)
            line += f" {np.mean([m.ape_rmse_m for m in b]):6.3f} {min(m.coverage for m in b):5.2f}"
            if a.glob:
                line += f" {np.mean([m.success_rate for m in runs(maps['full'], mode='global', prof=old)]):6.3f}"
        print(line + f"  {time.perf_counter() - t0:4.0f}", flush=True)
        walked = spec.split(":")[1] == "walk" or spec.split(":")[1].startswith("k00@")
        for name, rs in res.items():
            v = float(np.mean([m.ape_rmse_m for m in rs]))
            if walked and v > 0.5 * dr:
                fails.append(f"{spec} {name}: APE {v:.3f} > 0.5 x dead reckoning {dr:.3f}")
            if not walked and v > dr + 0.05:
                fails.append(f"{spec} {name}: APE {v:.3f} > dead reckoning {dr:.3f} + 0.05")
        if jumps:
            fails.append(f"{spec}: {jumps} estimate jumps > 2 m")
        if reseeds:
            fails.append(f"{spec}: {reseeds} kidnap detections in tracking (false alarms)")
        if cov < 0.9:
            fails.append(f"{spec}: coverage {cov:.2f} < 0.9")
        if ms.spurious > 0.15:
            fails.append(f"{spec}: spurious {ms.spurious:.3f} > 0.15")
        if spec.split(":")[1] in paths or spec.split(":")[1].startswith("k00@"):  # a real path: the map must take part
            if upd < 0.05:
                fails.append(f"{spec}: updates on {upd:.3f} < 5 % of frames")
            if unm > 0.5:
                fails.append(f"{spec}: {unm:.3f} > 50 % of observations gated as unmapped")
            if a.glob and gs < 0.8:
                fails.append(f"{spec}: global success {gs:.3f} < 0.8")
    print(f"\n{len(a.scenes)} scenes; checks failed: {len(fails)}", flush=True)
    for x in fails:
        print("  " + x)


if __name__ == "__main__":
    main()
