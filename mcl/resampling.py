"""Resampling: pure functions returning indexes (filterpy's interface), with an explicit generator."""

from __future__ import annotations

import numpy as np


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform offset u ~ U[0, 1/N); positions (u + i)/N; indexes into the weights' CDF (filterpy's algorithm)."""
    n = len(weights)
    positions = (rng.random() + np.arange(n)) / n
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0
    return np.searchsorted(cdf, positions, side="right").clip(0, n - 1)


def effective_sample_size(weights: np.ndarray) -> float:
    return float(1.0 / np.sum(weights**2))
