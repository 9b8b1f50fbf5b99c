"""Choose filter settings on validation scenes (seeds 100.. : never reported).

Each `--set` is one candidate: comma-separated MCLConfig fields over the kind's profile (`-` = the profile as
it is). For every validation scene (`KIND:MOTION:SEED[:FRAMES]`, rendered and mapped once under --work), the
full (uncompressed) map in each mode with `--filter-seeds` seeds, beside odometry-only in tracking: APE, its
ratio to dead reckoning (per scene, the worst), success, the share of diverged runs (APE > 10 × the success
threshold), converged runs, estimate jumps > 2 m, coverage, the share of frames updated, frames to a fix and the kidnap
detector's re-seeds (false: fired while the estimate was right). The chosen values
live in the kind's profile (ssrloc/experiments/profile.py). `--profile TOML` maps and perceives under other settings
(another `sim` sensor), `--features` with another backend (the real CNN: are the settings chosen under `sim` the ones
lite0 would choose?); each keeps its own maps under --work.

    python benchmarks/tune_filter.py --scenes replica:walk:100 replica:handheld:100:900 kitti:walk:100 \
        --set - obs_box=1,obs_sigma_extent=0 obs_box=1,obs_sigma_extent=0,update_min_d=0.2 --work W
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from ssrloc.compression import REFERENCE, from_bytes
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.controls import geometry_only
from ssrloc.experiments.localize import decode_map, filter_map, open_query, perceive_query, query_frames
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.profile import with_particles
from ssrloc.mapping import ObjectMap
from ssrloc.mcl import MCLConfig, localize

FIELDS = {f.name: f for f in fields(MCLConfig)}


def parse_set(text: str) -> dict:
    if text == "-":
        return {}
    out = {}
    for kv in text.split(","):
        k, v = kv.split("=")
        if k not in FIELDS:
            raise SystemExit(f"--set: {k} is not an MCLConfig field")
        t = FIELDS[k].type
        out[k] = v.lower() in ("1", "true") if t in ("bool", bool) else int(v) if t in ("int", int) else float(v)
    return out


def sensed(dataset: Path, profile: Path | None = None, features: str = "sim", maps: Path | None = None):
    """The dataset's query perceived and its map traversal mapped under `profile` (a settings TOML: e.g. another `sim`
    sensor) and `features` (a backend name: the real CNN); `maps`: a map folder kept there (made when absent).
    Returns (perceived, the full map decoded)."""
    if maps is None:
        omap, _ = map_dataset(dataset=dataset, out=None, profile=profile, features=features)
    else:
        if not (maps / "objects.json").is_file():
            map_dataset(dataset=dataset, out=maps, overwrite=True, profile=profile, features=features)
        omap = ObjectMap.load(maps)
    ds, seq, prof = open_query(dataset, None, profile)
    return perceive_query(ds, seq, prof, features=features), decode_map(from_bytes(compress_map(object_map=omap,
                                                                                                method=REFERENCE)[0]))


def load_scene(spec: str, work: Path, profile: Path | None = None, features: str = "sim"):
    """The validation scene's dataset (shared by every sensor), its map and query observations (`sensed`), the map
    kept per sensor."""
    parts = spec.split(":")
    kind, motion, seed = parts[0], parts[1], int(parts[2])
    frames = int(parts[3]) if len(parts) > 3 else None
    root = work / spec.replace(":", "-")
    if not (root / "dataset" / "scene.json").is_file():
        make_dataset(kind=kind, seed=seed, motion=motion, frames=frames, out=root / "dataset", overwrite=True)
    sensor = "-".join(x for x in (features if features != "sim" else "", profile.stem if profile else "") if x)
    per, full = sensed(root / "dataset", profile, features, root / (f"map-{sensor}" if sensor else "map"))
    return spec, per, full


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["replica:walk:100", "replica:walk:101"])
    ap.add_argument("--set", nargs="+", default=["-"], help="candidate settings (FIELD=V,FIELD=V or - for the profile)")
    ap.add_argument("--modes", default="tracking,global")
    ap.add_argument("--controls", action="store_true", help="also run geometry-only")
    ap.add_argument("--filter-seeds", type=int, default=2)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--work", default=None, help="keep the validation scenes and maps here (reused when present)")
    ap.add_argument("--profile", type=Path, default=None, help="a settings TOML over the kind's profile (e.g. a sensor)")
    ap.add_argument("--features", default="sim", help="feature backend of the maps and queries (e.g. efficientnet-lite0)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work or tmp)
        scenes = []
        for spec in args.scenes:
            spec, per, full = load_scene(spec, work, args.profile, args.features)
            dr = []
            for s in range(args.filter_seeds):
                r = localize(per.sequence, query_frames(full, per.observations), filter_map(full),
                             with_particles(per.profile, args.particles), np.random.default_rng(s), mode="tracking",
                             success_threshold_m=per.profile.eval.success_threshold_m, observe=False)
                dr.append(r.metrics.ape_rmse_m)
            scenes.append((spec, per, full, float(np.mean(dr))))
            print(f"scene {spec}: {len(full.centroids)} map objects, {len(per.sequence)} query frames, dead reckoning "
                  f"APE {np.mean(dr):.3f} m", flush=True)
        for text in args.set:
            over = parse_set(text)
            for name in ("full", "geometry-only") if args.controls else ("full",):
                for mode in args.modes.split(","):
                    ape, succ, div, conv, jumps, cov, upd, ratio, fix, rs, frs = [], [], [], [], [], [], [], [], [], [], []
                    for spec, per, full, dr in scenes:
                        m = full if name == "full" else geometry_only(full)
                        cfg = replace(with_particles(per.profile, args.particles), **over)
                        thr = per.profile.eval.success_threshold_m
                        frames, fmap = query_frames(m, per.observations), filter_map(m)
                        scene_ape = []
                        for s in range(args.filter_seeds):
                            r = localize(per.sequence, frames, fmap, cfg, np.random.default_rng(s), mode=mode,
                                         success_threshold_m=thr)
                            mt = r.metrics
                            ape.append(mt.ape_rmse_m); succ.append(mt.success_rate); div.append(mt.ape_rmse_m > 10 * thr)
                            conv.append(mt.converged); jumps.append(mt.jumps); cov.append(mt.coverage)
                            upd.append(r.updated.mean()); scene_ape.append(mt.ape_rmse_m)
                            rs.append(r.reseeds); frs.append(r.false_reseeds)
                            fix.append(mt.frames_to_converge if mt.converged else mt.frames - mt.from_frame)
                        ratio.append(np.mean(scene_ape) / dr)
                        print(f"    {text} {name} {mode} {spec}: APE {np.mean(scene_ape):.3f} m ({np.mean(scene_ape) / dr:.2f} "
                              f"x dead reckoning), frames to fix {np.mean(fix[-args.filter_seeds:]):.1f}, re-seeds "
                              f"{sum(rs[-args.filter_seeds:])} (false {sum(frs[-args.filter_seeds:])})", flush=True)
                    print(f"{text:40s} {name:13s} {mode:9s} APE {np.mean(ape):7.3f} m (max {np.max(ape):.3f})  "
                          f"vs dead reckoning: mean {np.mean(ratio):.2f}x, worst {np.max(ratio):.2f}x  success "
                          f"{np.mean(succ):.2f}  diverged {np.mean(div):.2f}  converged {sum(conv)}/{len(conv)}  jumps "
                          f"{sum(jumps)}  coverage {np.mean(cov):.2f}  updated {np.mean(upd):.2f}  frames to fix "
                          f"{np.mean(fix):.1f} (a run never converged: its remaining frames)  re-seeds {sum(rs)} (false {sum(frs)})",
                          flush=True)


if __name__ == "__main__":
    main()
