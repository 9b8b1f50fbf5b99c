"""eval sweeps: serial vs `--workers 2` vs `--ray auto` (local Ray, if installed) on one 40-object room — wall
time of each in the same run, and whether results.csv is byte-identical to the serial one. Then three 40-object
rooms on 2 workers with the next scene prepared while the last one localizes (the default) and without
(`evaluate(overlap_scenes=False)`, one scene after the other), same check.

    python benchmarks/bench_sweep.py [--part runners|overlap]
"""
import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from ssrloc.cli import main as cli  # noqa: E402
from ssrloc.compression import load_text_embedder  # noqa: E402
from ssrloc.compression.lm import load_lm  # noqa: E402
from ssrloc.experiments.evaluate import evaluate  # noqa: E402
from ssrloc.experiments.sweep import make_runner  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=["all", "runners", "overlap"], default="all")
    part = ap.parse_args().part
    with tempfile.TemporaryDirectory() as d:
        cli(["scene", "--kind", "replica", "--objects", "40", "--out", f"{d}/ds", "--quiet"])
        if part != "overlap":
            runners(d)
        if part != "runners":
            overlap(d)


def runners(d: str) -> None:
    base = ["eval", f"{d}/ds", "--methods", "full,pca-image,ssr", "--dims", "8,32", "--seeds", "2", "--particles", "2000",
            "--mode", "tracking,global", "--quiet"]
    runs = {"serial": [], "workers 2": ["--workers", "2"]}
    try:
        import ray  # noqa: F401

        runs["ray auto"] = ["--ray", "auto"]
    except ImportError:
        print("ray not installed: pip install '.[ray]' for the Ray row")
    times, csvs = {}, {}
    for name, extra in runs.items():
        t = time.perf_counter()
        cli(base + extra + ["--out", f"{d}/{name.replace(' ', '_')}"])
        times[name] = time.perf_counter() - t
        csvs[name] = Path(f"{d}/{name.replace(' ', '_')}/results.csv").read_bytes()
    for name in runs:
        print(f"{name:10s} {times[name]:7.1f} s  ratio to serial {times[name] / times['serial']:.2f}  "
              f"results.csv {'identical' if csvs[name] == csvs['serial'] else 'DIFFERS'}", flush=True)


def overlap(d: str) -> None:
    for i in (1, 2):
        cli(["scene", "--kind", "replica", "--seed", str(i), "--objects", "40", "--out", f"{d}/ds{i}", "--quiet"])
    scenes = [Path(f"{d}/ds"), Path(f"{d}/ds1"), Path(f"{d}/ds2")]
    load_lm(), load_text_embedder()  # loaded once per process: load them before either timing
    times, csvs = {}, {}
    for on in (False, True):
        out = Path(f"{d}/three-{on}")
        t = time.perf_counter()
        evaluate(out=out, dataset=scenes, methods=["full", "pca-image", "ssr"], dims=[8, 32], seeds=2,
                 modes=["tracking", "global"], runner=make_runner(2), overlap_scenes=on)
        times[on], csvs[on] = time.perf_counter() - t, (out / "results.csv").read_bytes()
    print(f"3 rooms, workers 2: one scene after the other {times[False]:.1f} s, next scene prepared while the last "
          f"localizes {times[True]:.1f} s (ratio {times[True] / times[False]:.2f}); results.csv "
          f"{'identical' if csvs[True] == csvs[False] else 'DIFFERS'}")


if __name__ == "__main__":  # spawned workers import this module: no work at import time
    main()
