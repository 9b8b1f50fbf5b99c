"""Paired comparisons: the difference is taken unit by unit (same scene, seed, query), its CI bootstrapped over
scenes; a consistent small difference is separated where unpaired spreads would overlap."""

import numpy as np
import pytest

from ssrloc.experiments.paired import compare


def test_pairing_separates_a_consistent_difference_that_unpaired_spreads_hide():
    rng = np.random.default_rng(0)
    scene_level = {s: rng.normal(1.0, 0.5, 4) for s in range(6)}  # scenes differ a lot; A is 0.05 better on every unit
    a = {s: v - 0.05 for s, v in scene_level.items()}
    b = dict(scene_level)
    p = compare(a, b, a_name="A", b_name="B", mode="tracking", metric="ape_rmse_m")
    assert p.delta == pytest.approx(-0.05) and p.ci95_high < 0 and p.verdict == "A better"
    assert p.n == 24 and p.scenes == 6 and p.ci_over == "scenes"
    pooled_a, pooled_b = np.concatenate(list(a.values())), np.concatenate(list(b.values()))
    assert abs(pooled_a.mean() - pooled_b.mean()) < pooled_b.std() / 4  # unpaired, the two would not separate


def test_no_difference_is_not_separated_and_the_bootstrap_is_deterministic():
    rng = np.random.default_rng(1)
    a = {s: rng.normal(0, 1, 5) for s in range(8)}
    b = {s: a[s] + rng.normal(0, 0.1, 5) * np.sign(rng.normal(size=5)) for s in range(8)}
    p = compare(a, b, a_name="A", b_name="B", mode="global", metric="success_rate")
    assert p.ci95_low < 0 < p.ci95_high and p.verdict == "not separated"
    assert compare(a, b, a_name="A", b_name="B", mode="global", metric="success_rate") == p


def test_one_scene_bootstraps_its_units_and_nan_units_are_left_out():
    a = {0: np.array([1.0, 0.0, 1.0, 1.0, np.nan, 1.0])}
    b = {0: np.array([0.0, 0.0, 0.0, 1.0, 1.0, 0.0])}
    p = compare(a, b, a_name="A", b_name="B", mode="tracking", metric="recall_at_1")
    assert p.ci_over == "units" and p.n == 5 and p.delta == pytest.approx(3 / 5)
    with pytest.raises(ValueError, match="not paired"):
        compare({0: [1.0, 2.0]}, {0: [1.0]}, a_name="A", b_name="B", mode="tracking", metric="ape_rmse_m")
    assert compare({0: [np.nan]}, {0: [1.0]}, a_name="A", b_name="B", mode="tracking", metric="ape_rmse_m") is None
