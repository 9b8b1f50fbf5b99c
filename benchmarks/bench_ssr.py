"""SSR training time for N = 2000, D = 1280 and encode/decode objects/s."""
import time

import numpy as np

from ssrloc.compression import fit
from ssrloc.compression.ssr import SSRConfig

rng = np.random.default_rng(0)
n, d = 2000, 1280
feats = rng.standard_normal((n, d)).astype(np.float32)
text = rng.standard_normal((n, 384)).astype(np.float32)
for epochs in (30, 100):
    t = time.perf_counter()
    codec = fit("ssr", feats, text, (4, 8, 16, 32, 64, 128), bits=8, ssr_cfg=SSRConfig(epochs=epochs, batch=256))
    print(f"SSR train N={n} D={d} epochs={epochs}: {time.perf_counter() - t:.1f} s")
t = time.perf_counter(); blobs = codec.encode_vectors(feats, text, 32); te = time.perf_counter() - t
t = time.perf_counter(); codec.decode_vectors(blobs, 32); td = time.perf_counter() - t
print(f"encode {n / te:.0f} objects/s, decode {n / td:.0f} objects/s (vector part, 32 dims @ 8 bits)")
