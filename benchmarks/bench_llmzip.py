"""LLMZip: the portable coder (`llmzip`: the exact-integer SmolLM2) beside the float coder of earlier containers
(`llmzip-float`), in one run: bytes per caption against each one's ideal code length, on the map captions of rooms
0/1 and on a held-out caption set (rooms 4/5); one caption's encode and decode time; whole-map tokens/s; and tokens/s
beside one competing CPU-bound process (this script starts it).

    python benchmarks/bench_llmzip.py                 # everything (~6 min here)
    python benchmarks/bench_llmzip.py --busy-only     # only the idle-vs-busy table (64 captions)

Busy: each coder codes the same captions in a fresh process, once on an idle machine and once beside a CPU-bound
Python loop (one core's worth of competition); the slowdown is busy time / idle time in the same run.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
if "--worker" not in sys.argv:  # a worker runs under exactly the OpenMP settings its parent gave it
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the CLI sets it

CODERS = ("llmzip", "llmzip-float")


def _map_captions(seeds=(0, 1)) -> list[str]:
    from ssrloc.experiments.make_map import map_dataset
    from ssrloc.experiments.make_scene import make_dataset

    caps = []
    with tempfile.TemporaryDirectory() as d:
        for seed in seeds:
            make_dataset(kind="replica", seed=seed, out=Path(d) / f"r{seed}")
            omap, _ = map_dataset(dataset=Path(d) / f"r{seed}", out=None)
            caps += omap.captions
    return caps


def _worker(captions_file: str, codec: str) -> None:
    from ssrloc.compression import load_text_codec

    caps = json.loads(Path(captions_file).read_text())
    t = time.perf_counter(); z = load_text_codec(codec); load = time.perf_counter() - t
    n = sum(len(z.tokens(c)) for c in caps)
    z.decode_many(z.encode_many(caps[:2]))  # the context pass, once per codec
    t = time.perf_counter(); s = z.encode_many(caps); te = time.perf_counter() - t
    t = time.perf_counter(); back = z.decode_many(s); td = time.perf_counter() - t
    assert back == caps
    print(json.dumps({"load_s": load, "tokens": n, "encode_tok_s": n / te, "decode_tok_s": n / td}))


def _run_worker(captions_file: str, codec: str, competitors: int) -> dict:
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(competitors)]
    try:
        out = subprocess.run([sys.executable, __file__, "--worker", captions_file, "--codec", codec],
                             capture_output=True, text=True, check=True).stdout
    finally:
        for h in hogs:
            h.kill(); h.wait()
    return json.loads(out.strip().splitlines()[-1])


def busy_table(caps: list[str]) -> None:
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(caps, f)
    print(f"\nbusy machine: {len(caps)} captions, {os.cpu_count()} cores; competitor = 1 CPU-bound process")
    print(f"{'coder':>13s} | {'idle enc':>8s} {'dec':>6s} | {'busy enc':>8s} {'dec':>6s} | slowdown enc / dec")
    for codec in CODERS:
        idle = _run_worker(f.name, codec, 0)
        busy = _run_worker(f.name, codec, 1)
        print(f"{codec:>13s} | {idle['encode_tok_s']:8.1f} {idle['decode_tok_s']:6.1f} | "
              f"{busy['encode_tok_s']:8.1f} {busy['decode_tok_s']:6.1f} | "
              f"{idle['encode_tok_s'] / busy['encode_tok_s']:.2f}x / {idle['decode_tok_s'] / busy['decode_tok_s']:.2f}x",
              flush=True)
    os.unlink(f.name)


def one_caption(z, caps: list[str], tokens: int = 18, n: int = 5) -> tuple[int, float, float]:
    """Median encode and decode seconds of `n` captions of about `tokens` tokens, one at a time."""
    pick = sorted(caps, key=lambda c: (abs(len(z.tokens(c)) - tokens), c))[:n]
    enc, dec = [], []
    for c in pick:
        t = time.perf_counter(); s = z.encode(c); enc.append(time.perf_counter() - t)
        t = time.perf_counter(); assert z.decode(s) == c; dec.append(time.perf_counter() - t)
    return int(np.median([len(z.tokens(c)) for c in pick])), float(np.median(enc)), float(np.median(dec))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", metavar="CAPTIONS_JSON", help=argparse.SUPPRESS)
    ap.add_argument("--codec", default="llmzip", help=argparse.SUPPRESS)
    ap.add_argument("--busy-only", action="store_true", help="skip the size / speed table")
    ap.add_argument("--busy-captions", type=int, default=64, help="captions coded per busy-table cell (default 64)")
    a = ap.parse_args()
    if a.worker:
        return _worker(a.worker, a.codec)

    from ssrloc.compression import load_text_codec
    from ssrloc.compression.llmzip import CHECKSUM_BYTES

    caps = _map_captions()
    if not a.busy_only:
        held = _map_captions((4, 5))
        print(f"{len(caps)} map captions (replica seeds 0, 1), mean {np.mean([len(c.encode()) for c in caps]):.1f} "
              f"bytes of UTF-8; held-out set: {len(held)} captions (seeds 4, 5)")
        rows = {}
        for name in CODERS:
            t = time.perf_counter(); z = load_text_codec(name); load = time.perf_counter() - t
            ntok = sum(len(z.tokens(c)) for c in caps)
            z.decode_many(z.encode_many(caps[:2]))  # warm up: the context pass, once per codec
            t = time.perf_counter(); streams = z.encode_many(caps); te = time.perf_counter() - t
            t = time.perf_counter(); back = z.decode_many(streams); td = time.perf_counter() - t
            assert back == caps
            n1, e1, d1 = one_caption(z, caps)
            rows[name] = dict(load=load, ntok=ntok, te=te, td=td, n1=n1, e1=e1, d1=d1,
                              bytes=np.mean([len(s) for s in streams]),
                              payload=np.mean([len(s) - CHECKSUM_BYTES for s in streams]),
                              ideal=z.ideal_bits(caps).mean() / 8, held_ideal=z.ideal_bits(held).mean() / 8,
                              held_bytes=np.mean([len(s) for s in z.encode_many(held)]))
            del z
        p, f = rows["llmzip"], rows["llmzip-float"]
        print(f"\n{'':14s} {'B/caption':>9s} {'ideal B':>8s} {'held-out B':>10s} {'held ideal':>10s} | "
              f"{'enc tok/s':>9s} {'dec tok/s':>9s} | one caption ({p['n1']} tokens) enc / dec | load")
        for name, r in rows.items():
            print(f"{name:14s} {r['bytes']:9.2f} {r['ideal']:8.2f} {r['held_bytes']:10.2f} {r['held_ideal']:10.2f} | "
                  f"{r['ntok'] / r['te']:9.0f} {r['ntok'] / r['td']:9.0f} | {r['e1'] * 1e3:6.0f} / {r['d1'] * 1e3:4.0f} ms "
                  f"| {r['load']:.1f} s")
        print(f"portable / float: map captions {p['bytes'] / f['bytes']:.3f}x bytes ({p['ideal'] / f['ideal']:.3f}x ideal), "
              f"held-out {p['held_bytes'] / f['held_bytes']:.3f}x bytes ({p['held_ideal'] / f['held_ideal']:.3f}x ideal); "
              f"whole map {(f['te'] / p['te']):.2f}x / {(f['td'] / p['td']):.2f}x faster (encode / decode); one caption "
              f"{f['e1'] / p['e1']:.2f}x / {f['d1'] / p['d1']:.2f}x")
        for name in ("brotli", "zstd", "zlib", "raw"):
            c = load_text_codec(name)
            print(f"{name:7s} {np.mean([len(c.encode(x)) for x in caps]):6.2f} B/caption")
    busy_table(caps[: a.busy_captions])


if __name__ == "__main__":
    main()
