"""LLMZip: bytes per caption against the ideal code length and other codecs, whole-map tokens/s (the batched coder
against the first one, block by block, in the same run, and how many of its streams equal that one's: a batch's
numbers depend on its shape, so only the decoder's running the same batches is guaranteed), one
caption's cost, LM load time, and tokens/s on a busy machine (this script starts the competing process).

    python benchmarks/bench_llmzip.py                 # captions of the replica seed 0 and 1 maps
    python benchmarks/bench_llmzip.py --busy-only     # only the idle-vs-busy table (64 captions)

Busy: each configuration codes the same captions in a fresh process (OpenMP reads its wait policy at load),
once on an idle machine and once beside a CPU-bound Python loop (one core's worth of competition); the
slowdown is busy time / idle time in the same run. ACTIVE is OpenMP's spin-waiting default, PASSIVE what
the `ssrloc` CLI sets.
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


def _worker(captions_file: str, threads: int) -> None:
    from ssrloc.compression import load_text_codec

    caps = json.loads(Path(captions_file).read_text())
    t = time.perf_counter(); z = load_text_codec("llmzip", threads=threads); load = time.perf_counter() - t
    n = sum(len(z.tokens(c)) for c in caps)
    t = time.perf_counter(); s = z.encode_many(caps); te = time.perf_counter() - t
    t = time.perf_counter(); back = z.decode_many(s); td = time.perf_counter() - t
    assert back == caps
    print(json.dumps({"load_s": load, "tokens": n, "encode_tok_s": n / te, "decode_tok_s": n / td}))


def _run_worker(captions_file: str, threads: int, omp_env: dict, competitors: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(omp_env)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(competitors)]
    try:
        out = subprocess.run([sys.executable, __file__, "--worker", captions_file, "--threads", str(threads)], env=env,
                             capture_output=True, text=True, check=True).stdout
    finally:
        for h in hogs:
            h.kill(); h.wait()
    return json.loads(out.strip().splitlines()[-1])


# libgomp: unset = spin ~300k iterations then sleep; ACTIVE = spin (nearly) forever; PASSIVE = sleep at once;
# GOMP_SPINCOUNT = spin that many iterations then sleep.
OMP_CONFIGS = [(2, {}), (2, {"OMP_WAIT_POLICY": "ACTIVE"}), (2, {"OMP_WAIT_POLICY": "PASSIVE"}),
               (2, {"GOMP_SPINCOUNT": "10000"}), (2, {"GOMP_SPINCOUNT": "100000"}), (1, {"OMP_WAIT_POLICY": "PASSIVE"})]


def weight_pass_floor(model) -> tuple[float, float]:
    """(MB, ms): the float32 weights one LM step must read (every parameter once; a tied embedding is the output
    projection's, read whole there) and the fastest of five passes reading them (a sum over each tensor, at the
    codec's two threads) -- no one-row step can be faster than that pass, whatever its overhead."""
    import torch

    params = {p.data_ptr(): p.detach() for p in model.parameters()}  # tied tensors once
    mb = sum(p.numel() * p.element_size() for p in params.values()) / 1e6
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        best = float("inf")
        for _ in range(5):
            t = time.perf_counter()
            for p in params.values():
                p.sum()
            best = min(best, time.perf_counter() - t)
    finally:
        torch.set_num_threads(old)
    return mb, best * 1e3


def busy_table(caps: list[str]) -> None:
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(caps, f)
    print(f"\nbusy machine: {len(caps)} captions, blocks of 16, {os.cpu_count()} cores; competitor = 1 CPU-bound process")
    print(f"{'threads':>7s} {'OpenMP waiting':>22s} | {'idle enc':>8s} {'dec':>6s} | {'busy enc':>8s} {'dec':>6s} | "
          "slowdown enc / dec")
    for threads, omp_env in OMP_CONFIGS:
        label = " ".join(f"{k}={v}" for k, v in omp_env.items()) or "libgomp default"
        idle = _run_worker(f.name, threads, omp_env, 0)
        busy = _run_worker(f.name, threads, omp_env, 1)
        print(f"{threads:7d} {label[-22:]:>22s} | {idle['encode_tok_s']:8.1f} {idle['decode_tok_s']:6.1f} | "
              f"{busy['encode_tok_s']:8.1f} {busy['decode_tok_s']:6.1f} | "
              f"{idle['encode_tok_s'] / busy['encode_tok_s']:.2f}x / {idle['decode_tok_s'] / busy['decode_tok_s']:.2f}x",
              flush=True)
    os.unlink(f.name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", metavar="CAPTIONS_JSON", help=argparse.SUPPRESS)
    ap.add_argument("--threads", type=int, default=2, help=argparse.SUPPRESS)
    ap.add_argument("--busy-only", action="store_true", help="skip the size / speed table")
    ap.add_argument("--busy-captions", type=int, default=64, help="captions coded per busy-table cell (default 64)")
    a = ap.parse_args()
    if a.worker:
        return _worker(a.worker, a.threads)

    from ssrloc.compression import load_text_codec
    from ssrloc.compression.llmzip import CHECKSUM_BYTES

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from reference_llmzip import encode_blockwise

    caps = _map_captions()
    if not a.busy_only:
        t = time.perf_counter(); z = load_text_codec("llmzip"); load = time.perf_counter() - t
        ntok = sum(len(z.tokens(c)) for c in caps)
        z.encode(caps[0]); z.encode_many(caps[:16])  # warm up: the context passes are computed once per codec
        t = time.perf_counter(); ref = encode_blockwise(z, caps); tr = time.perf_counter() - t
        t = time.perf_counter(); streams = z.encode_many(caps); te = time.perf_counter() - t
        t = time.perf_counter(); back = z.decode_many(streams); td = time.perf_counter() - t
        assert back == caps
        same = sum(x == y for x, y in zip(ref, streams))
        print(f"batched coder vs the block-by-block coder, same run: {ntok / tr:.0f} -> {ntok / te:.0f} tokens/s encode "
              f"({tr / te:.2f}x); decode {ntok / td:.0f} tokens/s; identical streams {same}/{len(caps)}")
        k = len(caps) // 2
        batch = next(g[-1][1] - g[0][0] for g in z._groups(len(caps)) if g[0][0] <= k < g[-1][1])
        t = time.perf_counter(); one = z.decode_at(streams, k); t1 = time.perf_counter() - t
        assert one == caps[k]
        t = time.perf_counter(); s1 = z.encode(caps[k]); t_enc1 = time.perf_counter() - t
        t = time.perf_counter(); assert z.decode(s1) == caps[k]; t_dec1 = time.perf_counter() - t
        n1 = len(z.tokens(caps[k]))
        mb, ms = weight_pass_floor(z.lm.model)
        print(f"one caption ({n1} tokens): encode {t_enc1 * 1e3:.0f} ms, decode {t_dec1 * 1e3:.0f} ms "
              f"({t_enc1 * 1e3 / (n1 - 1):.0f} / {t_dec1 * 1e3 / (n1 - 1):.0f} ms per LM step); one pass over the LM's "
              f"{mb:.0f} MB of float32 weights takes {ms:.1f} ms here ({mb / ms:.1f} GB/s), so its {n1 - 1} one-row "
              f"steps cannot take less than {(n1 - 1) * ms:.0f} ms (memory-bound)")
        ideal = z.ideal_bits(caps) / 8
        payload = np.array([len(s) - CHECKSUM_BYTES for s in streams])
        print(f"{len(caps)} map captions (replica seeds 0, 1), mean {np.mean([len(c.encode()) for c in caps]):.1f} "
              f"bytes of UTF-8, {ntok / len(caps):.1f} tokens")
        print(f"llmzip  {np.mean([len(s) for s in streams]):6.2f} B/caption = coder {payload.mean():.2f} B "
              f"(ideal code length {ideal.mean():.2f} B, overhead {payload.mean() - ideal.mean():+.2f} B) "
              f"+ {CHECKSUM_BYTES} B checksum")
        for name in ("brotli", "zstd", "zlib", "raw"):
            c = load_text_codec(name)
            print(f"{name:7s} {np.mean([len(c.encode(x)) for x in caps]):6.2f} B/caption")
        print(f"LM load {load:.1f} s; whole map: encode {ntok / te:.0f} tokens/s, decode {ntok / td:.0f} tokens/s "
              f"({ntok} tokens, 2 threads); random access to caption {k}: {t1 * 1e3:.0f} ms "
              f"(decodes the batch it was coded in, {batch} captions; all {len(caps)}: {td * 1e3:.0f} ms)")
    busy_table(caps[: a.busy_captions])


if __name__ == "__main__":
    main()
