"""Principal directions, as `pca-image`, `pca-text` and ssr2's start fit them."""

from __future__ import annotations

import numpy as np


def pca(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and the top-k principal directions (k, D); zero rows past the data's rank."""
    mean = x.mean(0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    comps = np.zeros((k, x.shape[1]))
    r = min(k, len(vt))
    comps[:r] = vt[:r]
    # deterministic sign: the largest-magnitude coefficient of each component is positive
    signs = np.sign(comps[np.arange(k), np.abs(comps).argmax(1)])
    comps *= np.where(signs == 0, 1, signs)[:, None]
    return mean.astype(np.float32), comps.astype(np.float32)
