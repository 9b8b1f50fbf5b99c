"""The noise measure of the sensor calibration pages (benchmarks/calibrate_sensor.py, stop 68): the weighted
must-hold statistics that a redraw of a scene's objects re-measures, and the paired delete-half jackknife over them.
Synthetic views only (no scene): each check is computed here by hand from the same features."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("calibrate_sensor", ROOT / "benchmarks" / "calibrate_sensor.py")
cs = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("calibrate_sensor", cs)  # its dataclasses look their module up
_spec.loader.exec_module(cs)


def _views(n_obj: int, per: int, dim: int, rng: np.random.Generator, spread: float = 1.5):
    """`per` noisy views of each of `n_obj` objects (groups of two look-alikes, three classes), as map and query."""
    centre = rng.normal(size=(n_obj, dim))
    gt = np.repeat(np.arange(10, 10 + n_obj), per)  # ids need not start at 0
    group = np.repeat(np.arange(n_obj) // 2, per)
    cls = [f"c{i % 3}" for i in np.repeat(np.arange(n_obj), per)]

    def feats():
        return np.repeat(centre, per, axis=0) + spread * rng.normal(size=(n_obj * per, dim))

    v = cs.Views(frames=[None] * len(gt), dets=[None] * len(gt), gt=gt, group=group, cls=cls)
    return v, feats(), v, feats()


def _by_hand(mv, mf, qv, qf):
    ids = np.unique(mv.gt)
    m = np.stack([mf[mv.gt == i].mean(0) for i in ids])
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    q = qf / np.linalg.norm(qf, axis=1, keepdims=True)
    cos = q @ m.T
    own = np.searchsorted(ids, qv.gt)
    cls = np.array(mv.cls)[np.searchsorted(mv.gt, ids)]
    other = cls[None, :] != np.array(qv.cls)[:, None]
    _, sv, _ = np.linalg.svd(m - m.mean(0), full_matrices=False)
    return {"r1_full": float((np.argmax(cos, 1) == own).mean()), "cos_same": float(cos[np.arange(len(q)), own].mean()),
            "cos_other": float(cos[other].mean()), "ev_top8": float((sv[:8] ** 2).sum() / (sv**2).sum())}


def test_unit_weights_give_the_plain_statistics_and_a_zero_weight_drops_the_object():
    rng = np.random.default_rng(0)
    mv, mf, qv, qf = _views(30, 4, 24, rng)
    chk = cs.Checked(mv, mf, qv, qf)
    got, want = chk(np.ones(30, dtype=int)), _by_hand(mv, mf, qv, qf)
    for k, v in want.items():
        assert got[k] == pytest.approx(v, abs=1e-12), k
    assert 0.2 < got["r1_full"] < 0.95  # a case where R@1 can move either way
    # weights of 2 everywhere are weights of 1; a weight of 0 is the scene without that object, map and queries
    assert chk(np.full(30, 2)) == pytest.approx(got, abs=1e-12)
    keep = np.ones(30, dtype=int)
    keep[[0, 7, 8, 19]] = 0
    sub = np.isin(mv.gt, np.unique(mv.gt)[keep == 1])
    view = cs.Views([None] * int(sub.sum()), [None] * int(sub.sum()), mv.gt[sub], mv.group[sub],
                    [c for c, s in zip(mv.cls, sub) if s])
    alone = cs.Checked(view, mf[sub], view, qf[sub])(np.ones(26, dtype=int))
    assert chk(keep) == pytest.approx(alone, abs=1e-12)
    # an object drawn twice weighs twice: its query views count double in R@1
    twice = np.ones(30, dtype=int)
    twice[3] = 2
    hits = np.argmax(chk.cos, 1) == chk.qpos
    w = np.where(chk.qpos == 3, 2.0, 1.0)
    assert chk(twice)["r1_full"] == pytest.approx(float(w @ hits / w.sum()), abs=1e-12)


def test_the_paired_halves_measure_the_noise_of_the_difference_only():
    rng = np.random.default_rng(1)
    mv, mf, qv, qf = _views(40, 5, 24, rng)
    a = cs.Checked(mv, mf, qv, qf)
    # a sensor against itself: no noise in Δ whatever the halves
    same = cs.paired_halves(a, a, 20, np.random.default_rng(2))
    assert all(np.abs(v).max() == 0 for v in same.values())
    # against a second, independent draw of views: centred deviations, the same for the same generator
    b = cs.Checked(mv, mf + 0.5 * rng.normal(size=mf.shape), qv, qf + 0.5 * rng.normal(size=qf.shape))
    d1, d2 = cs.paired_halves(a, b, 50, np.random.default_rng(3)), cs.paired_halves(a, b, 50, np.random.default_rng(3))
    assert set(d1) == set(cs.TOLERANCE)
    for k in d1:
        assert len(d1[k]) == 50 and np.array_equal(d1[k], d2[k]), k
        assert abs(d1[k].mean()) < 1e-12, k
    assert np.sqrt(np.mean(d1["r1_full"] ** 2)) > 0.005  # R@1 of two sensors moves with the objects drawn


def test_a_miss_is_measured_only_when_its_interval_clears_the_band():
    assert cs.verdict(0.029, 0.03, 0.02) == "✓"
    assert cs.verdict(-0.05, 0.03, 0.02) == "✗ (noise)"  # −0.05 + 1.96 × 0.02 reaches into the band
    assert cs.verdict(0.08, 0.03, 0.02) == "✗ measured"
    assert cs.verdict(0.08, 0.03, None) == "✗"


def test_the_yardstick_counts_checks_and_whole_seeds_within_against_lite0():
    from types import SimpleNamespace

    base = {k: 0.5 for k in cs.TOLERANCE}

    def scene(**sib):  # lite0 at `base`; the sibling moved by `sib`
        return SimpleNamespace(ref={"efficientnet-lite0": base, "lite1": {**base, **{k: 0.5 + v for k, v in sib.items()}}})

    scenes = [scene(), scene(r1_full=0.031), scene(ev_top8=-0.049, cos_other=0.029)]
    sim_rows = [base, base, {**base, "cos_same": 0.45}]  # sim: its third seed 0.05 off in one cosine
    rows = cs.yardstick(scenes, sim_rows, ["lite1"], "sim")
    cell = {c[0]: c[2:] for c in ([x.strip() for x in r.strip("| ").split("|")] for r in rows[2:])}
    sd = np.std([0, 0.031, 0], ddof=1)
    assert cell["r1_full"] == ["+0.000 … +0.000, SD 0.000 (3 of 3)", f"+0.000 … +0.031, SD {sd:.3f} (2 of 3)"]  # 0.031 > 0.03
    assert cell["ev_top8"][1].endswith(" (3 of 3)")  # its own tolerance, 0.05
    assert cell["cos_same"][0].startswith("-0.050 … +0.000") and cell["cos_same"][0].endswith(" (2 of 3)")
    n = 3 * len(cs.TOLERANCE)
    assert cell["checks within"] == [f"{n - 1} of {n}", f"{n - 1} of {n}"]
    assert cell["seeds with every check within"] == ["2 of 3", "2 of 3"]
