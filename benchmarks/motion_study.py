"""Per scene: does the map ever make the odometry worse? Unseen scene seeds (never the validation seeds 100..),
each rendered, mapped and localized with the kind's profile: mapping spurious / recovered, then in tracking
(`--filter-seeds` seeds) dead reckoning, the full map and optionally SSR at `--ssr-dims`: APE, its ratio to
dead reckoning, p95, estimate jumps > 2 m and coverage. One row per scene, then the checks of issue 23
(full <= 0.5 x dead reckoning on every walked scene, <= dead reckoning + 0.05 m on handheld paths, no jump,
coverage >= 0.9, spurious <= 0.15).

    python benchmarks/motion_study.py --scenes replica:walk:3 ... kitti:walk:3 ... replica:handheld:3 \
        [--path tum=../shared/data/tum_fr2_desk_orb.txt] --work /tmp/motion
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ssrloc.compression import REFERENCE, from_bytes, load_text_embedder
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.localize import decode_map, open_query, perceive_query, run_localization
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset


def scene(spec: str, work: Path, paths: dict[str, Path]):
    kind, motion, seed, *rest = spec.split(":")
    root = work / spec.replace(":", "-")
    if not (root / "dataset" / "scene.json").is_file():
        make_dataset(kind=kind, seed=int(seed), out=root / "dataset", overwrite=True, frames=int(rest[0]) if rest else None,
                     **({"path": paths[motion]} if motion in paths else {"motion": motion}))
    omap, summary = map_dataset(dataset=root / "dataset", out=root / "map", overwrite=True)
    return root, omap, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", required=True, help="KIND:MOTION:SEED[:FRAMES] (MOTION: walk, handheld or a --path name; FRAMES: map frames)")
    ap.add_argument("--path", nargs="*", default=[], help="NAME=FILE: a real trajectory used as MOTION NAME")
    ap.add_argument("--filter-seeds", type=int, default=2)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--ssr-dims", type=int, default=0, help="also SSR at this size (0: off)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/motion"))
    a = ap.parse_args()
    paths = {k: Path(v) for k, v in (p.split("=", 1) for p in a.path)}
    embedder = load_text_embedder() if a.ssr_dims else None
    fails: list[str] = []
    print(f"{'scene':24s} {'obj':>4s} {'spur':>5s} {'recov':>5s} {'DR':>6s} {'full':>6s} {'ratio':>5s} {'p95':>6s} "
          f"{'jumps':>5s} {'cover':>5s}" + (f" {'ssr':>6s} {'ratio':>5s}" if a.ssr_dims else "") + "   s", flush=True)
    for spec in a.scenes:
        t0 = time.perf_counter()
        root, omap, ms = scene(spec, a.work, paths)
        ds, seq, prof = open_query(root / "dataset", None)
        per = perceive_query(ds, seq, prof, embedder=embedder)
        maps = {"full": decode_map(from_bytes(compress_map(object_map=omap, method=REFERENCE)[0]))}
        if a.ssr_dims:
            maps["ssr"] = decode_map(from_bytes(compress_map(object_map=omap, method="ssr", dims=[a.ssr_dims],
                                                             text_codec="raw")[0]))

        def runs(dec, observe=True):
            return [run_localization(per, dec, particles=a.particles, seed=s, mode="tracking", observe=observe).metrics
                    for s in range(a.filter_seeds)]

        dr = float(np.mean([m.ape_rmse_m for m in runs(maps["full"], observe=False)]))
        res = {k: runs(v) for k, v in maps.items()}
        f = res["full"]
        ape = float(np.mean([m.ape_rmse_m for m in f]))
        jumps, cov, p95 = sum(m.jumps for m in f), min(m.coverage for m in f), max(m.p95_m for m in f)
        line = (f"{spec:24s} {len(omap):4d} {ms.spurious:5.3f} {ms.recovered:5.3f} {dr:6.3f} {ape:6.3f} {ape / dr:5.2f} "
                f"{p95:6.3f} {jumps:5d} {cov:5.2f}")
        if a.ssr_dims:
            sa = float(np.mean([m.ape_rmse_m for m in res["ssr"]]))
            line += f" {sa:6.3f} {sa / dr:5.2f}"
        print(line + f"  {time.perf_counter() - t0:4.0f}", flush=True)
        walked = spec.split(":")[1] == "walk"
        for name, rs in res.items():
            v = float(np.mean([m.ape_rmse_m for m in rs]))
            if walked and v > 0.5 * dr:
                fails.append(f"{spec} {name}: APE {v:.3f} > 0.5 x dead reckoning {dr:.3f}")
            if not walked and v > dr + 0.05:
                fails.append(f"{spec} {name}: APE {v:.3f} > dead reckoning {dr:.3f} + 0.05")
        if jumps:
            fails.append(f"{spec}: {jumps} estimate jumps > 2 m")
        if cov < 0.9:
            fails.append(f"{spec}: coverage {cov:.2f} < 0.9")
        if ms.spurious > 0.15:
            fails.append(f"{spec}: spurious {ms.spurious:.3f} > 0.15")
    print(f"\n{len(a.scenes)} scenes; checks failed: {len(fails)}", flush=True)
    for x in fails:
        print("  " + x)


if __name__ == "__main__":
    main()
