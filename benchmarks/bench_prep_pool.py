"""Where an eval's cores go (issue 53, item 2): the same N-room eval run by this checkout and, with --before, by
another checkout of the project (`git worktree add /tmp/before <commit>`), on `--workers 2`, serially and (with --ray)
on a Ray cluster started here with `ray start --head`. Every run starts cold (`--no-cache`: its scenes rendered, mapped
and fitted again). While each runs, the CPU time of the eval's own process and of its worker processes is sampled every
0.5 s (psutil), so the table says how busy the machine was in the first minute and what share of the work the parent
did. results.csv and paired.csv of every run are compared byte for byte with the first run's.

    python benchmarks/bench_prep_pool.py [--rooms 10] [--objects 30] [--frames 60] [--before /tmp/before] [--ray]

--before runs the other checkout's `ssrloc` package (PYTHONPATH), but with an editable install the stage packages
(`ssrloc.scenes`, `.mapping`, `.compression`, `.mcl`) still resolve to the installed checkout (setuptools' editable
finder maps them): compare checkouts whose stages are the same (as 58a19f3 and this change), or link them in the other
checkout first (`for p in scenes mapping compression mcl; do ln -s ../$p /tmp/before/ssrloc/$p; done`).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parent.parent


def watch(cmd: list[str], env: dict, cwd: Path) -> dict:
    """Run `cmd`, sampling the CPU seconds of it and of its descendants; -> wall, parent and worker CPU seconds,
    and the mean number of busy cores in the first 60 s."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    me = psutil.Process(p.pid)
    seen: dict[int, float] = {}  # descendant pid -> its last CPU seconds
    own = 0.0
    first_min = None
    while p.poll() is None:
        try:
            c = me.cpu_times()
            own = c.user + c.system
            for ch in me.children(recursive=True):
                try:
                    ct = ch.cpu_times()
                    seen[ch.pid] = ct.user + ct.system
                except psutil.Error:
                    pass
        except psutil.Error:
            pass
        if first_min is None and time.perf_counter() - t0 >= 60:
            first_min = (own + sum(seen.values())) / (time.perf_counter() - t0)
        time.sleep(0.5)
    err = p.stderr.read().decode()
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{err[-2000:]}")
    wall = time.perf_counter() - t0
    workers = sum(seen.values())
    return {"wall": wall, "parent": own, "workers": workers, "first_min": first_min if first_min is not None else
            (own + workers) / wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rooms", type=int, default=10)
    ap.add_argument("--scene-seed", type=int, default=3)
    ap.add_argument("--objects", type=int, default=30)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--methods", default="full,pca-image")
    ap.add_argument("--before", type=Path, help="another checkout of the project: its eval on --workers 2, first")
    ap.add_argument("--serial", action="store_true", help="also the serial run")
    ap.add_argument("--ray", action="store_true", help="also on a Ray cluster (ray start --head --port 6399)")
    ap.add_argument("--work", type=Path, default=None)
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="bench-prep-"))
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    base = [sys.executable, "-m", "ssrloc.cli", "eval", "--kind", "replica", "--scenes", str(a.rooms), "--scene-seed",
            str(a.scene_seed), "--objects", str(a.objects), "--frames", str(a.frames), "--methods", a.methods, "--dims", "8",
            "--seeds", "2", "--mode", "global", "--no-cache", "--quiet"]
    runs: list[tuple[str, list[str], Path]] = []
    if a.before is not None:
        runs.append((f"before ({a.before.name}), --workers 2", ["--workers", "2"], a.before))
    runs.append(("this checkout, --workers 2", ["--workers", "2"], ROOT))
    if a.serial:
        runs.append(("this checkout, serial", [], ROOT))
    ray = str(Path(sys.executable).parent / "ray")
    if a.ray:
        subprocess.run([ray, "stop", "--force"], capture_output=True)
        subprocess.run([ray, "get-auth-token", "--generate"], check=True, capture_output=True)
        subprocess.run([ray, "start", "--head", "--port=6399", "--num-cpus=2", "--include-dashboard=false",
                        "--disable-usage-stats"], check=True, capture_output=True)
        runs.append(("this checkout, --ray 127.0.0.1:6399", ["--ray", "127.0.0.1:6399"], ROOT))
    out = {}
    try:
        for i, (name, extra, src) in enumerate(runs):
            env = dict(os.environ, PYTHONPATH=str(src))  # the checkout's packages before the installed ones
            r = watch(base + extra + ["--out", str(work / f"run{i}")], env, src)
            out[name] = r
            print(f"{name}: {r['wall']:.1f} s", file=sys.stderr, flush=True)
    finally:
        if a.ray:
            subprocess.run([ray, "stop", "--force"], capture_output=True)
    print(f"{a.rooms} rooms (seeds {a.scene_seed}..{a.scene_seed + a.rooms - 1}, {a.objects} objects, {a.frames} frames), "
          f"methods {a.methods} @8, 2 filter seeds, global, cold (--no-cache); {os.cpu_count()} cores")
    print("| run | wall [s] | parent CPU [s] | workers' CPU [s] | parent share | busy cores, first 60 s | results.csv | paired.csv |")
    print("|---|---:|---:|---:|---:|---:|---|---|")
    ref = {f: (work / "run0" / f).read_bytes() for f in ("results.csv", "paired.csv")}
    for i, (name, r) in enumerate(out.items()):
        same = ["reference" if i == 0 else "identical" if (work / f"run{i}" / f).read_bytes() == ref[f] else "DIFFERS"
                for f in ref]
        share = r["parent"] / max(r["parent"] + r["workers"], 1e-9)
        print(f"| {name} | {r['wall']:.1f} | {r['parent']:.1f} | {r['workers']:.1f} | {share:.2f} | {r['first_min']:.2f} | "
              f"{same[0]} | {same[1]} |")
    if len(out) > 1 and a.before is not None:
        names = list(out)
        print(f"wall time, this checkout / before on --workers 2: {out[names[1]]['wall'] / out[names[0]]['wall']:.2f}")


if __name__ == "__main__":
    main()
