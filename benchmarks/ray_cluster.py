"""An eval on a real Ray cluster (issue 53, item 4): `ray start --head` on this machine (its own processes, its own
port, not `ray.init()` in the caller), the same eval serially, on `--workers 2` and as `--ray HOST:PORT` tasks with
one Ray worker killed (-9) while it prepares a scene (scenes are rendered, mapped and fitted as Ray tasks too), and
once while it runs a cell: Ray retries the task, and results.csv and paired.csv must be the serial run's, byte for
byte. Prints the wall times and the comparison; needs `pip install 'ray>=2.9'`.

    python benchmarks/ray_cluster.py [--work /tmp/ray-cluster] [--port 6399]

A cluster's nodes share one cache when SSRLOC_CACHE (or `eval --cache DIR`) names a folder every node mounts at
the same path: each worker writes the runs it finishes there (here the runs use --no-cache, so every cell runs).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def ssrloc(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([str(BIN / "ssrloc"), *args], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def kill_one_running_task(log: list[str], stop: threading.Event, title: str, what: str) -> None:
    """Kill -9 the first Ray worker seen running a task of `title` (its process title, e.g. ray::_ray_cell), once."""
    while not stop.is_set():
        p = subprocess.run(["pgrep", "-f", title], capture_output=True, text=True).stdout.split()
        if p:
            time.sleep(1.0)  # mid-task
            subprocess.run(["kill", "-9", p[0]])
            log.append(f"killed Ray worker {p[0]} while it ran {what}")
            return
        time.sleep(0.1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("/tmp/ray-cluster"))
    ap.add_argument("--port", type=int, default=6399)
    a = ap.parse_args()
    shutil.rmtree(a.work, ignore_errors=True)
    a.work.mkdir(parents=True)
    scenes = []
    for seed in (3, 4):
        d = a.work / f"room{seed}"
        ssrloc("scene", "--kind", "replica", "--seed", str(seed), "--objects", "30", "--frames", "60", "--out", str(d), "--quiet")
        scenes.append(str(d))
    base = [*scenes, "--methods", "full,pca-image", "--dims", "8", "--seeds", "3", "--mode", "tracking,global",
            "--quiet", "--no-cache"]
    ray = str(BIN / "ray")
    subprocess.run([ray, "stop", "--force"], capture_output=True)
    # Ray >= 2.5x starts a head only with a cluster token (~/.ray/auth_token, made once; every node needs the same)
    subprocess.run([ray, "get-auth-token", "--generate"], check=True, capture_output=True)
    subprocess.run([ray, "start", "--head", f"--port={a.port}", "--num-cpus=2", "--include-dashboard=false",
                    "--disable-usage-stats"], check=True, capture_output=True)
    try:
        t = {"serial": ssrloc("eval", *base, "--out", str(a.work / "serial")),
             "--workers 2": ssrloc("eval", *base, "--workers", "2", "--out", str(a.work / "workers"))}
        t[f"--ray 127.0.0.1:{a.port}"] = ssrloc("eval", *base, "--ray", f"127.0.0.1:{a.port}", "--out", str(a.work / "ray0"))
        log = []
        # a worker killed while it prepares a scene (render, map, fit: a ray::_ray_call task), then one killed mid-cell
        for out, title, what in (("rayprep", "ray::_ray_call", "a scene's preparation"), ("ray", "ray::_ray_cell", "a cell")):
            stop = threading.Event()
            killer = threading.Thread(target=kill_one_running_task, args=(log, stop, title, what))
            killer.start()
            try:
                t[f"--ray, a worker killed in {what}"] = ssrloc("eval", *base, "--ray", f"127.0.0.1:{a.port}", "--out",
                                                                str(a.work / out))
            finally:
                stop.set()
                killer.join()
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True)
    for name, s in t.items():
        print(f"{name:24s} {s:6.1f} s")
    print("\n".join(log) or "no Ray worker was seen running a cell (nothing killed)")
    for f in ("results.csv", "paired.csv"):
        ref = (a.work / "serial" / f).read_bytes()
        same = {d: (a.work / d / f).read_bytes() == ref for d in ("workers", "ray0", "rayprep", "ray")}
        print(f"{f}: " + ", ".join(f"{d} {'identical' if v else 'DIFFERS'}" for d, v in same.items()) + " to the serial run")


if __name__ == "__main__":
    main()
