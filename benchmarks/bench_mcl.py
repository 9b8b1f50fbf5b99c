"""ms per filter update at 1k / 10k particles x 30 observations x 1k map objects; replay speed."""
import time

import numpy as np

from ssrloc.mcl import MCLConfig, ParticleFilter

rng = np.random.default_rng(0)
n_map, m = 1000, 64
cent = rng.uniform(-50, 50, (n_map, 3)); ext = rng.uniform(0.2, 2, (n_map, 3))
match = rng.standard_normal((n_map, m)); match /= np.linalg.norm(match, axis=1, keepdims=True)
obs_c = rng.uniform(-5, 5, (30, 3)); q = match[rng.integers(n_map, size=30)]
odom = np.eye(4); odom[2, 3] = 0.1
for P in (1000, 10000):
    pf = ParticleFilter(MCLConfig(particles=P), rng, cent, ext, match)
    pf.init_tracking(np.eye(4))
    t = time.perf_counter()
    for _ in range(10):
        pf.predict(odom, np.eye(3), np.eye(3)); pf.update(obs_c, q, np.eye(3)); pf.estimate()
    ms = (time.perf_counter() - t) / 10 * 1000
    print(f"particles={P}: x 30 obs x {n_map} map objects: {ms:7.2f} ms/update ({100 / ms:.1f}x a 10 Hz sensor)")
