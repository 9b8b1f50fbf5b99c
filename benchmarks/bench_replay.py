"""Whole-sequence replay: `scene`, `map` and `localize` (2000 particles, tracking) as a user runs them, each
a separate CLI process, with frames/s and peak RSS per stage and the total.

    python benchmarks/bench_replay.py                  # the whole KITTI 00 path (all 4541 poses) and a 90-object room
    python benchmarks/bench_replay.py --only kitti --length-m 1000
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def stage(argv: list[str]) -> tuple[dict, float, float]:
    """Run `ssrloc ARGV --json`; -> (its JSON figures, seconds, peak RSS of that process in GiB)."""
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_WAIT_POLICY="PASSIVE")
    t = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "ssrloc.cli", *argv, "--json", "--quiet"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.communicate()
    dt = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"ssrloc {' '.join(argv)} failed: {err.strip()}")
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # max over children so far
    return json.loads(out.strip().splitlines()[-1]), dt, rss


def replay(kind: str, root: Path, length_m: str | None) -> None:
    ds, mp, ctr = root / f"{kind}-ds", root / f"{kind}-map", root / f"{kind}.ssrz"
    scene_args = ["scene", "--kind", kind, "--out", str(ds)] + (["--length-m", length_m] if length_m else [])
    s, t_scene, rss1 = stage(scene_args)
    frames = sum(s["frames"].values())
    m, t_map, rss2 = stage(["map", str(ds), "--out", str(mp)])
    _, t_c, _ = stage(["compress", str(mp), "--method", "pca-image", "--dims", "16", "--out", str(ctr)])
    loc, t_loc, rss3 = stage(["localize", str(ds), "--map", str(ctr), "--particles", "2000", "--mode", "tracking"])
    total = t_scene + t_map + t_c + t_loc
    print(f"{kind}: {s['objects']} objects, traversals {s['frames']} frames, {s['length_m']} m")
    print(f"  scene    {t_scene:7.1f} s  {frames / t_scene:6.1f} frames/s (render + write, both traversals)  "
          f"peak RSS so far {rss1:.2f} GiB")
    print(f"  map      {t_map:7.1f} s  {m['frames'] / t_map:6.1f} frames/s ({m['objects']} objects, recovered "
          f"{m.get('recovered')}, spurious {m.get('spurious')})  peak RSS so far {rss2:.2f} GiB")
    print(f"  compress {t_c:7.1f} s  (pca-image 16 dims)")
    print(f"  localize {t_loc:7.1f} s  {loc['frames'] / t_loc:6.1f} frames/s (2000 particles, APE {loc['ape_rmse_m']:.3f} m, "
          f"{loc['ms_per_update']:.1f} ms/update)  peak RSS so far {rss3:.2f} GiB")
    print(f"  total    {total / 60:7.1f} min", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=["kitti", "replica"])
    ap.add_argument("--length-m", default="all", help="KITTI window (default: all = the whole KITTI 00 path)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        if a.only in (None, "replica"):
            replay("replica", Path(d), None)
        if a.only in (None, "kitti"):
            replay("kitti", Path(d), a.length_m)


if __name__ == "__main__":
    main()
