"""Does the map belong to the scene? The share of observations a run's map leaves unexplained
(`mcl.unexplained_share`: landing, under the run's estimate, farther than the kind's match radius from every map
object), with each scene's own map and with another scene's, in tracking and global mode — what
`EvalProfile.wrong_map_share` is chosen from (validation seeds) and checked on (unseen seeds: no false warning).

    python benchmarks/wrong_map.py --kind replica --seeds 100,101,102 --work /tmp/wm   # validation: choose the threshold
    python benchmarks/wrong_map.py --kind replica --seeds 3,4,5,6,7 --work /tmp/wm      # unseen: count false warnings

Prints one row per (scene, map, mode): the map's scene, unexplained, unmapped, updated, APE, and whether the note
fires at the profile's threshold; then the largest right-map and the smallest wrong-map share per mode.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.localize import localize_dataset
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.experiments.profile import DEFAULT_PROFILES
from ssrloc.core.types import SceneKind


def _scene(kind: str, seed: int, work: Path, length_m: float | None) -> tuple[Path, Path]:
    data, cont = work / f"{kind}-{seed}", work / f"{kind}-{seed}.ssrz"
    if not data.exists():
        make_dataset(kind=kind, seed=seed, out=data, length_m=length_m if kind == "kitti" else None)
    if not cont.exists():
        omap, _ = map_dataset(dataset=data, out=None)
        compress_map(object_map=omap, method="full", dims=[512], out=cont)
    return data, cont


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kind", default="replica", choices=[k.value for k in SceneKind])
    ap.add_argument("--seeds", default="100,101,102")
    ap.add_argument("--work", type=Path, required=True, help="scenes and containers are kept here between runs")
    ap.add_argument("--modes", default="tracking,global")
    ap.add_argument("--length-m", type=float, default=200.0, help="kitti window")
    ap.add_argument("--particles", type=int, default=None)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    a.work.mkdir(parents=True, exist_ok=True)
    scenes = {s: _scene(a.kind, s, a.work, a.length_m) for s in seeds}
    ev = DEFAULT_PROFILES[SceneKind(a.kind)].eval
    print(f"{a.kind}: threshold wrong_map_share {ev.wrong_map_share}, radius {ev.match_radius_m} m")
    print("scene  map    mode      unexplained  unmapped  updated   APE [m]  note")
    worst = {}
    for i, s in enumerate(seeds):
        for m in (s, seeds[(i + 1) % len(seeds)]):
            for mode in a.modes.split(","):
                r = localize_dataset(dataset=scenes[s][0], map_path=scenes[m][1], mode=mode, particles=a.particles)
                right = m == s
                flag = r.unexplained > ev.wrong_map_share
                print(f"{s:5d} {m:5d}  {mode:9s} {r.unexplained:10.3f} {r.unmapped:9.3f} {r.updated:8.3f} "
                      f"{r.ape_rmse_m:9.3f}  {'WARN' if flag else '-'}")
                key = (mode, right)
                worst[key] = (max if right else min)(worst.get(key, r.unexplained), r.unexplained)
    for mode in a.modes.split(","):
        print(f"{mode}: right maps at most {worst.get((mode, True), float('nan')):.3f}, wrong maps at least "
              f"{worst.get((mode, False), float('nan')):.3f}")


if __name__ == "__main__":
    main()
