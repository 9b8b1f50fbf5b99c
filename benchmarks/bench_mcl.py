"""ms per observation update of the particle filter, against the first wave's kernel in the same run.

Map objects at street density (one per ~25 m² over an area that grows with the map), 30 observations of
real map objects 2-15 m from the robot, particles spread 3 m around it; descriptors 64-d. `distinct`:
queries are noisy copies of their objects' descriptors (sparse candidates); `geometry-only`: all equal
(every observation dense, candidates from the spatial grid).

    python benchmarks/bench_mcl.py

Each row also gives the terms per (particle, observation): the candidates scored and those within 37 nats of the
pair's largest, which the kernel must exponentiate (below that a term cannot change a float64 sum): the cost of
an update follows that count, and the look-alike rows hold 10-35 of them where a distinct observation holds 1.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from reference_kernel import observation_loglik_topk  # noqa: E402

from ssrloc.mcl import MCLConfig, ParticleFilter  # noqa: E402


def setup(n_map: int, particles: int, rng, geometry_only: bool = False, groups: int = 0, m2_per_object: float = 25.0,
          typical_range_m: float = 8.0):
    side = np.sqrt(m2_per_object * n_map)
    cent = np.column_stack([rng.uniform(0, side, (n_map, 2)), rng.uniform(0, 3, n_map)])
    ext = rng.uniform(0.3, 2.0, (n_map, 3))
    m = 64
    match = rng.standard_normal((n_map, m)).astype(np.float32)
    match /= np.linalg.norm(match, axis=1, keepdims=True)
    robot = np.array([side / 2, side / 2, 1.5])
    near = np.flatnonzero(np.linalg.norm(cent[:, :2] - robot[:2], axis=1) < min(15.0, side / 2))
    picks = rng.choice(near, 30, replace=len(near) < 30)
    obs = cent[picks] - robot  # in a level camera at yaw 0: camera z forward = world x, camera x = -world y
    obs_cam = np.column_stack([-obs[:, 1], -obs[:, 2], obs[:, 0]])
    q = match[picks] + 0.3 * rng.standard_normal((30, m)).astype(np.float32) / np.sqrt(m)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if geometry_only:
        match, q = np.ones((n_map, 1), np.float32), np.ones((30, 1), np.float32)
    if groups:  # look-alikes: n_map / groups identical descriptors per group, each query its group's (all dense)
        match = match[np.arange(n_map) % groups]
        q = match[picks]
    pf = ParticleFilter(MCLConfig(particles=particles, typical_range_m=typical_range_m), rng, cent, ext, match)
    pf.xyz = robot + rng.standard_normal((particles, 3)) * [3.0, 3.0, 0.05]
    pf.yaw = rng.normal(0, 0.3, particles)
    return pf, obs_cam, q


def terms_per_pair(pf, obs, q, n: int = 500) -> tuple[float, float]:
    """Per (particle, observation), over the first n particles: the candidates the kernel scores, and how many of
    their terms lie within 37 nats of the pair's largest (the ones it must exponentiate: below that a term cannot
    change the sum in float64). The kernel's cost follows the second."""
    tilt = np.eye(3)
    pf.observation_loglik(obs, q, tilt)
    (g, a), prep = pf._last, pf._prep
    c, s = np.cos(pf.yaw[:n]), np.sin(pf.yaw[:n])
    cand = near = 0
    for j in range(len(g)):
        w = np.column_stack([pf.xyz[:n, 0] + c * g[j, 0] - s * g[j, 1], pf.xyz[:n, 1] + s * g[j, 0] + c * g[j, 1],
                             pf.xyz[:n, 2] + g[j, 2]])
        if a.sp_n[j] > 0:
            idx, scale, const = a.sp_idx[j, :a.sp_n[j]], prep[3][j, :a.sp_n[j]], prep[4][j, :a.sp_n[j]]
        else:
            row = a.dense_row[j]
            idx = np.flatnonzero(prep[7][row] != -np.inf)
            scale, const = prep[6][row, idx], prep[7][row, idx]
        r = np.maximum(np.abs(w[:, None, :] - pf.map_c[idx][None]) - pf.map_h[idx][None], 0.0)
        t = (r ** 2).sum(-1) * scale + const
        cand += t.size
        near += int((t > t.max(1, keepdims=True) - 37.0).sum())
    return cand / n / len(g), near / n / len(g)


def time_it(fn, reps: int = 25) -> float:
    """Best of `reps` calls in ms (the shared machine's other tenants make single calls 1-2x slower)."""
    fn()  # warm up (compilation, caches)
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return 1000 * best


def main() -> None:
    rng = np.random.default_rng(0)
    tilt = np.eye(3)
    print(f"{'case':<28}{'new [ms]':>10}{'first wave [ms]':>17}{'ratio':>8}")
    for n_map, particles in ((1000, 1000), (1000, 10000), (10000, 10000)):
        for geo in (False, True):
            pf, obs, q = setup(n_map, particles, rng, geo)
            new = time_it(lambda: pf.observation_loglik(obs, q, tilt))
            old = time_it(lambda: observation_loglik_topk(pf.xyz, pf.yaw, pf.map_c, pf.map_sigma, pf.map_match, obs, q, tilt))
            label = f"{particles // 1000}k particles, {n_map // 1000}k obj{' geo' if geo else ''}"
            print(f"{label:<28}{new:>10.2f}{old:>17.2f}{old / new:>8.2f}   terms/pair {'%.1f scored, %.1f within 37 nats' % terms_per_pair(pf, obs, q)}")
    # look-alike groups in a room (90 objects over ~65 m², as `replica`): each dense observation walks its
    # candidates, not every object of the cells around its landing point; and at street density, where the cells
    # hold fewer objects than the candidates and the cell walk is kept
    import ssrloc.mcl.filter as mf

    walk = mf.dense_candidates
    cells = lambda grid, la: (np.arange(len(la) + 1, dtype=np.int64) * 10**9, np.zeros(0, np.int64))  # noqa: E731
    print(f"{'look-alikes (dense)':<34}{'candidates':>11}{'cell walk':>11}{'ratio':>8}  bits")
    for n_map, per, m2, label in ((90, 12, 0.7, "room"), (90, 4, 0.7, "room"), (1000, 12, 25.0, "street")):
        pf, obs, q = setup(n_map, 10000, rng, groups=n_map // per, m2_per_object=m2, typical_range_m=4.0 if m2 < 5 else 8.0)
        mf.dense_candidates = walk
        a = time_it(lambda: pf.observation_loglik(obs, q, tilt))
        la = pf.observation_loglik(obs, q, tilt)
        mf.dense_candidates = cells
        b = time_it(lambda: pf.observation_loglik(obs, q, tilt))
        same = np.array_equal(la, pf.observation_loglik(obs, q, tilt))
        mf.dense_candidates = walk
        label = f"10k particles, {label} {n_map} obj, {per}/group"
        print(f"{label:<34}{a:>11.2f}{b:>11.2f}{b / a:>8.2f}  {'identical' if same else 'DIFFER'}   terms/pair "
              f"{'%.1f scored, %.1f within 37 nats' % terms_per_pair(pf, obs, q)}")
    # a whole filter step (predict + update + estimate), the figure the goal is about
    pf, obs, q = setup(1000, 10000, rng)
    odom = np.eye(4)
    odom[2, 3] = 0.1

    def step():
        pf.predict(odom, tilt, tilt)
        pf.update(obs, q, tilt)
        pf.estimate()

    print(f"full step (predict + update + estimate), 10k particles x 30 obs x 1k objects: {time_it(step):.2f} ms")


if __name__ == "__main__":
    main()
