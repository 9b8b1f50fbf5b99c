"""Real handheld motion: a Replica-style room built around the TUM RGB-D fr2_desk camera path (ORB-SLAM poses,
`scene --path`). On it the plain filter (an update every frame, the estimate at the heaviest mode at once) is
worse than dead reckoning and overconfident; the indoor profile (updates after 0.2 m / 0.5 rad of odometry, the
estimate moving to another mode after 3 s) must stay within 5 cm of dead reckoning with the true pose inside the
cloud's 95 % region on at least 90 % of frames, and the plain filter must fail the coverage bound (the test
that tells the two apart); on a map of half the room, the unmapped gate must hold the coverage bound. Also: the
mapper's support rule removes most spurious objects of a handheld map."""

from __future__ import annotations

from dataclasses import replace
import numpy as np
import pytest

from helpers import perceived_of
from ssrloc.compression import REFERENCE, from_bytes
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.controls import ControlMap
from ssrloc.experiments.localize import decode_map, run_localization
from ssrloc.experiments.make_map import map_dataset
from ssrloc.experiments.make_scene import make_dataset
from ssrloc.scenes.generate import TUM_FR2_DESK


@pytest.fixture(scope="module")
def tum_room(tmp_path_factory):
    d = tmp_path_factory.mktemp("tum")
    make_dataset(kind="replica", seed=0, path=TUM_FR2_DESK, out=d / "ds")
    omap, summary = map_dataset(dataset=d / "ds", out=d / "map")
    perceived = perceived_of(d / "ds")
    full = decode_map(from_bytes(compress_map(object_map=omap, method=REFERENCE)[0]))
    return perceived, full, summary


def _run(perceived, full, observe=True, **filter_fields):
    prof = perceived.profile
    p = replace(perceived, profile=replace(prof, filter=replace(prof.filter, **filter_fields)))
    return run_localization(p, full, particles=1000, seed=0, mode="tracking", observe=observe).metrics


def test_indoor_filter_on_a_real_handheld_path_is_no_worse_than_dead_reckoning(tum_room):
    perceived, full, _ = tum_room
    dr = _run(perceived, full, observe=False).ape_rmse_m
    chosen = _run(perceived, full)
    plain = _run(perceived, full, update_min_d=0.0, update_min_a=0.0, switch_s=0.0, unmapped_gate_m=0.0)
    assert chosen.ape_rmse_m <= dr + 0.05, (chosen.ape_rmse_m, dr)
    assert chosen.coverage >= 0.9, chosen.coverage
    assert plain.coverage < 0.9, plain.coverage  # the bound that separates them


def test_a_partial_map_does_not_pull_the_tracked_cloud_to_look_alikes(tum_room):
    """The map holds only the room's objects with x below the median: the camera also sees objects the map does not
    hold. Without the unmapped gate those observations land on mapped look-alikes for the particles placed wrongly
    and the estimate leaves the true pose (the cloud sure of it: coverage 0.71); with augmented MCL's injection in
    tracking as well, the injected particles start there. The indoor profile gates (an observation with no
    look-alike within 0.3 m + 1 x its landing spread of where the tracked estimate puts it is left out) and does
    not inject in tracking. Measured 2026-12-23, the room laid out around where the path's camera looks (1000
    particles, seed 0): 0.163 m, coverage 1.00 with the gate; 0.477 m, coverage 0.39 without it; without it and
    injecting 0.549 m with an estimate that jumps to a look-alike (largest error 3.24 m against 0.89 m); dead
    reckoning 0.090 m, the full map 0.121 m. (The room around the camera positions alone, 2026-12-18: 0.165 / 0.363 /
    1.212 m.)"""
    perceived, full, _ = tum_room
    keep = full.centroids[:, 0] < np.median(full.centroids[:, 0])
    part = ControlMap(full.centroids[keep], full.extents[keep], [full.captions[i] for i in np.flatnonzero(keep)],
                      full.match[keep], "partial", full.query)
    chosen, ungated = _run(perceived, part), _run(perceived, part, unmapped_gate_m=0.0)
    injecting = _run(perceived, part, unmapped_gate_m=0.0, inject_tracking=True)
    assert chosen.ape_rmse_m <= 0.6 * ungated.ape_rmse_m, (chosen.ape_rmse_m, ungated.ape_rmse_m)
    assert chosen.coverage >= 0.9 > ungated.coverage, (chosen.coverage, ungated.coverage)  # the gate holds the bound
    assert ungated.ape_max_m <= 0.6 * injecting.ape_max_m, (ungated.ape_max_m, injecting.ape_max_m)  # the jump


def test_support_rule_removes_spurious_objects_of_a_handheld_map(tmp_path):
    """A handheld camera sees each object in many consecutive frames: detections of one-off segments pass
    min_detections but not the visibility support rule (MapperConfig.min_support)."""
    make_dataset(kind="replica", seed=5, motion="handheld", frames=150, objects=40, out=tmp_path / "ds")
    with_rule = map_dataset(dataset=tmp_path / "ds", out=tmp_path / "m1")[1]
    prof = tmp_path / "p.toml"
    prof.write_text("[replica.mapper]\nmin_support = 0.0\n")
    without = map_dataset(dataset=tmp_path / "ds", out=tmp_path / "m0", profile=prof)[1]
    # measured 2026-12-17: spurious 0.000 with the rule, 0.105 without (recovered 1.0 both)
    assert without.spurious > 0.05 and with_rule.spurious < 0.5 * without.spurious, (with_rule.spurious, without.spurious)
    assert with_rule.recovered >= without.recovered - 0.1
    assert np.isfinite(with_rule.spurious)
