"""Compile ssrloc's numba kernels into their on-disk cache (`cache=True`: `__pycache__` beside each module) by running
the pipeline once on a tiny room: render, perceive, map, compress, localize, and LLMZip captions. `make setup`
runs it, so the first `ssrloc demo` and each test worker load the kernels instead of compiling them (~11 s of CPU in
`demo --quick` alone; each xdist worker and CLI subprocess compiled its own copy before the cache was written).

    python tools/warm_kernels.py        # prints the seconds it took (cold ~17 s, warm ~8 s here)
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def main() -> int:
    from ssrloc.compression import from_bytes, load_text_codec
    from ssrloc.experiments.compress import compress_map
    from ssrloc.experiments.localize import decode_map, open_query, perceive_query, run_localization
    from ssrloc.experiments.make_map import map_dataset
    from ssrloc.experiments.make_scene import make_dataset

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ssrloc-warm-") as tmp:
        ds = Path(tmp) / "room"
        make_dataset(kind="replica", seed=0, out=ds, objects=20, frames=16)  # the renderer's shading kernel
        omap, _ = map_dataset(dataset=ds, out=None)  # perception's and the mapper's kernels
        data, _ = compress_map(object_map=omap, method="pca-image", dims=[4], bits=8, text_codec="raw")
        d, seq, prof = open_query(ds, None)
        run_localization(perceive_query(d, seq, prof), decode_map(from_bytes(data)), particles=64, seed=0,
                         mode="global")  # the filter's likelihood kernel
    # the portable coder: its integer model quantized once into its cache; its kernels at one row (the int32 product)
    # and at a map's rows (BLAS products: other signatures); then the float coder's interval kernel
    captions = [f"a white table number {i}" for i in range(30)]
    for name, texts in (("llmzip", captions[:1]), ("llmzip", captions), ("llmzip-float", captions[:1])):
        codec = load_text_codec(name)
        if codec.decode_many(codec.encode_many(texts)) != texts:
            raise SystemExit(f"{name} round trip failed while warming its kernels")
    print(f"numba kernels compiled and cached in {time.perf_counter() - t0:.1f} s (a second run loads them)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
