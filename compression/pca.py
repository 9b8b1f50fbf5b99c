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
    return mean.astype(np.float32), _signed(comps).astype(np.float32)


def _signed(comps: np.ndarray) -> np.ndarray:
    """A deterministic sign: the largest-magnitude coefficient of each component is positive (in place)."""
    signs = np.sign(comps[np.arange(len(comps)), np.abs(comps).argmax(1)])
    comps *= np.where(signs == 0, 1, signs)[:, None]
    return comps


def pca_from_moments(n: float, total: np.ndarray, second: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """`pca` from pooled moments instead of the rows: n rows, their sum (D,) and Σ x xᵀ (D, D), in float64 (SSR-FL's
    ssr2 start: every node sends only these, summed over the nodes). The same directions as `pca` up to rounding
    (an eigendecomposition of the scatter matrix instead of an SVD of the rows), the same sign rule; zero rows past
    min(n, D)."""
    n = float(n)
    mean = np.asarray(total, np.float64) / n
    scatter = np.asarray(second, np.float64) - n * np.outer(mean, mean)
    vals, vecs = np.linalg.eigh((scatter + scatter.T) / 2)
    order = np.argsort(vals)[::-1]
    comps = np.zeros((k, len(mean)))
    r = min(k, int(n), len(mean))
    comps[:r] = vecs[:, order[:r]].T
    return mean.astype(np.float32), _signed(comps).astype(np.float32)
