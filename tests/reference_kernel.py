"""The observation likelihood as the first wave computed it (float32 numpy, semantic top-k only), kept as
the reference the numba kernel must reproduce (tests/test_mcl.py) and race (benchmarks/bench_mcl.py)."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ssrloc.core.geometry import BODY_FROM_CV

LOG_2PI = np.log(2 * np.pi)


def observation_loglik_topk(xyz, yaw, map_c, map_sigma, map_match, centroids_cam, query_match, tilt, top_k=5, tau=0.05,
                            obs_sigma_range=0.02, outlier_logp=-9.0):
    """Per particle: Σ_j log( Σ_{k in top-k(j)} softmax(sim_jk / τ) · N(r_pjk; σ_k) + outlier ).  -> (P,)"""
    J = len(centroids_cam)
    if J == 0 or len(map_c) == 0:
        return np.zeros(len(xyz))
    sim = query_match @ map_match.T
    k = min(top_k, sim.shape[1])
    top = np.argpartition(-sim, k - 1, axis=1)[:, :k]
    s = np.take_along_axis(sim, top, 1) / tau
    assoc = np.exp(s - logsumexp(s, axis=1, keepdims=True))
    g = (centroids_cam @ (tilt @ BODY_FROM_CV[:3, :3]).T).astype(np.float32)
    cy, sy = np.cos(yaw).astype(np.float32)[:, None], np.sin(yaw).astype(np.float32)[:, None]
    xyz = xyz.astype(np.float32)
    mc = map_c[top].astype(np.float32)
    sig = map_sigma[top] + obs_sigma_range * np.linalg.norm(centroids_cam, axis=1)[:, None]
    scale = (-0.5 / sig**2).astype(np.float32)
    const = (np.log(assoc) - 3 * np.log(sig) - 1.5 * LOG_2PI).astype(np.float32)
    wx = xyz[:, 0:1] + cy * g[None, :, 0] - sy * g[None, :, 1]
    wy = xyz[:, 1:2] + sy * g[None, :, 0] + cy * g[None, :, 1]
    wz = xyz[:, 2:3] + g[None, :, 2]
    r2 = np.square(wx[:, :, None] - mc[None, :, :, 0])
    r2 += np.square(wy[:, :, None] - mc[None, :, :, 1])
    r2 += np.square(wz[:, :, None] - mc[None, :, :, 2])
    x = r2 * scale + const
    top_x = x.max(axis=2)
    log_mix = top_x + np.log(np.exp(x - top_x[:, :, None]).sum(axis=2))
    return np.logaddexp(log_mix, np.float32(outlier_logp)).sum(1, dtype=np.float64)
