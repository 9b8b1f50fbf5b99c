"""Paired comparisons of two evaluation rows: the same scene, filter seed and query, method A against method B.

Each row contributes, per scene, its units: one value per filter seed (APE, success rate of a localization run;
every method runs with the same seeds, so the runs share their random numbers until their estimates part) or
one per query detection (recall@1: a hit or a miss). A comparison takes the difference unit by unit,
its mean over all units (`delta`, A − B) and a 95 % CI by bootstrap over scenes (whole scenes resampled with
replacement, the units of each kept together: scenes are what a result generalises over). With a single scene
the bootstrap is over its units instead, and `ci_over` says so. "A beats B" only where the CI excludes 0.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

METRICS = ("ape_rmse_m", "success_rate", "frames_to_fix", "recall_at_1")
LOWER_IS_BETTER = {"ape_rmse_m": True, "success_rate": False, "frames_to_fix": True, "recall_at_1": False}
BOOTSTRAP = 2000


@dataclass(frozen=True)
class Paired:
    a: str
    b: str
    mode: str
    metric: str
    delta: float  # mean of A − B over the paired units
    ci95_low: float
    ci95_high: float
    n: int  # paired units (scene x seed, or scene x query)
    scenes: int
    ci_over: str  # "scenes" or "units" (one scene)

    @property
    def separated(self) -> bool:
        """The CI excludes 0: the two rows differ on this metric."""
        return self.ci95_low > 0 or self.ci95_high < 0

    @property
    def verdict(self) -> str:
        """'A better', 'B better' or 'not separated' (by the metric's direction)."""
        if not self.separated:
            return "not separated"
        a_lower = self.delta < 0
        return "A better" if a_lower == LOWER_IS_BETTER[self.metric] else "B better"

    def to_json(self) -> dict:
        return dict(asdict(self), verdict=self.verdict)


def compare(a: dict, b: dict, *, a_name: str, b_name: str, mode: str, metric: str, seed: int = 0) -> Paired | None:
    """a, b : scene -> (U,) per-unit values of the two rows (the same units in the same order). None when no scene
    has paired finite units."""
    diffs = []
    for scene in sorted(set(a) & set(b), key=str):
        x, y = np.asarray(a[scene], float), np.asarray(b[scene], float)
        if x.shape != y.shape:
            raise ValueError(f"scene {scene}: {x.shape} and {y.shape} units are not paired")
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.any():
            diffs.append(x[ok] - y[ok])
    if not diffs:
        return None
    rng = np.random.default_rng(seed)
    pooled = np.concatenate(diffs)
    if len(diffs) > 1:
        sums, counts = np.array([d.sum() for d in diffs]), np.array([len(d) for d in diffs])
        pick = rng.integers(0, len(diffs), (BOOTSTRAP, len(diffs)))
        boot = sums[pick].sum(1) / counts[pick].sum(1)
        over = "scenes"
    else:
        pick = rng.integers(0, len(pooled), (BOOTSTRAP, len(pooled)))
        boot = pooled[pick].mean(1)
        over = "units"
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return Paired(a_name, b_name, mode, metric, float(pooled.mean()), float(lo), float(hi), int(len(pooled)), len(diffs),
                  over)
