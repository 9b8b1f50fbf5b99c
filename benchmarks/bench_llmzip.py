"""Mean bytes per caption (llmzip, zlib, zstd, brotli, raw) on scene captions; whole-map tokens/s."""
import time
import tempfile
from pathlib import Path

import numpy as np

from ssrloc import pipeline
from ssrloc.compression import load_text_codec
from ssrloc.compression.llmzip import CHECKSUM_BYTES

with tempfile.TemporaryDirectory() as d:
    caps = []
    for kind, seed in (("replica", 0), ("replica", 1), ("kitti", 0)):
        pipeline.make_dataset(kind, seed, Path(d) / f"{kind}{seed}")
        omap, _ = pipeline.map_dataset(Path(d) / f"{kind}{seed}", None)
        caps += omap.captions
z = load_text_codec("llmzip")
ntok = sum(len(z.tokens(c)) for c in caps)
t = time.perf_counter(); streams = z.encode_many(caps); te = time.perf_counter() - t
t = time.perf_counter(); back = z.decode_many(streams); td = time.perf_counter() - t
assert back == caps
ideal = z.ideal_bits(caps) / 8
print(f"{len(caps)} captions, mean {np.mean([len(c.encode()) for c in caps]):.1f} chars")
print(f"llmzip  {np.mean([len(s) for s in streams]):6.2f} B/caption (ideal {ideal.mean():.2f} + {CHECKSUM_BYTES} checksum)")
for name in ("zlib", "zstd", "brotli", "raw"):
    c = load_text_codec(name)
    print(f"{name:7s} {np.mean([len(c.encode(x)) for x in caps]):6.2f} B/caption")
print(f"encode {ntok / te:.0f} tokens/s, decode {ntok / td:.0f} tokens/s ({ntok} tokens)")
