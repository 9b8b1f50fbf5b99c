"""eval sweeps: serial vs `--workers 2` vs `--ray auto` (local Ray, if installed) on one 40-object room — wall
time of each in the same run, and whether results.csv is byte-identical to the serial one. (Where a pool's cores go
over ten rooms, scenes prepared as tasks against the code before: benchmarks/bench_prep_pool.py.)

    python benchmarks/bench_sweep.py
"""
import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from ssrloc.cli import main as cli  # noqa: E402


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    with tempfile.TemporaryDirectory() as d:
        cli(["scene", "--kind", "replica", "--objects", "40", "--out", f"{d}/ds", "--quiet"])
        runners(d)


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


if __name__ == "__main__":  # spawned workers import this module: no work at import time
    main()
