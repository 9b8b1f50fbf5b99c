"""Particle filter, APE (cross-checked with evo), trajectories and rerun output."""

import numpy as np
import pytest

from helpers import decoded_of, perceived_of
from ssrloc.experiments.localize import Perceived, run_localization
from ssrloc.experiments.settings import mcl_config
from ssrloc.mapping import corrupt_observations
from ssrloc.mcl import systematic_resample
from ssrloc.mcl.metrics import ape_rmse


@pytest.fixture(scope="module")
def replica_full(default_replica):
    root, omap, _ = default_replica
    return perceived_of(root), decoded_of(omap, "full", [1], 32)


def test_systematic_resample_matches_filterpy(rng):
    from filterpy.monte_carlo import systematic_resample as fp

    w = rng.random(200); w /= w.sum()
    np.random.seed(7)
    expect = fp(w)
    class _G:  # the same uniform offset filterpy drew
        def __init__(self): np.random.seed(7); self.u = np.random.random()
        def random(self): return self.u
    np.testing.assert_array_equal(systematic_resample(w, _G()), expect)


def test_tracking_replica_full(replica_full):
    perceived, decoded = replica_full
    res = run_localization(perceived, decoded, particles=2000, seed=0)
    assert res.metrics.ape_rmse_m <= 0.15
    assert res.metrics.success_rate >= 0.9


def test_global_converges_replica(replica_full):
    perceived, decoded = replica_full
    res = run_localization(perceived, decoded, particles=3000, seed=0, global_init=True)
    assert 0 <= res.metrics.convergence_frame <= 30
    assert np.linalg.norm(res.estimate[-10:, :3, 3] - res.ground_truth[-10:, :3, 3], axis=1).max() < 0.5


def test_tracking_kitti_full(default_kitti):
    root, omap, _ = default_kitti
    res = run_localization(perceived_of(root), decoded_of(omap, "full", [1], 32), particles=2000, seed=0)
    assert res.metrics.ape_rmse_m <= 1.5


def test_kidnapped_robot_recovers(replica_full):
    from ssrloc.mcl import localize

    perceived, decoded = replica_full
    seq, obs = perceived.sequence, perceived.observations
    ok = 0
    k = 30
    for s in range(20):
        # teleport: the robot is carried 1.5 m and turned; odometry does not see it.  The observations of
        # the true (teleported) poses are the same frames seen from elsewhere, so we replay the frames of a
        # later part of the sequence by re-indexing instead: frames k.. come from frame k + shift.
        shift = 25
        idx = np.r_[np.arange(k), np.arange(k + shift, len(seq))]
        sub = type(seq)(seq.name, seq.timestamps_s[idx], seq.world_from_cam[idx], seq.K, seq.width, seq.height,
                        seq.odom_prev_from_cur[idx].copy(), seq.load_frame)
        sub.odom_prev_from_cur[k] = np.eye(4)  # the jump is invisible to odometry
        res = localize(sub, [obs[i] for i in idx], decoded, decoded.query, mcl_config(perceived.profile, 2000),
                       np.random.default_rng(s))
        err = np.linalg.norm(res.estimate[:, :3, 3] - res.ground_truth[:, :3, 3], axis=1)
        after = err[k:k + 30]
        if (after < 0.5).any() and err[-5:].max() < 0.5:
            ok += 1
    assert ok >= 18, ok


def test_no_detections_and_outliers_do_not_crash(replica_full):
    perceived, decoded = replica_full
    bad = corrupt_observations(perceived.observations, 0.5, np.random.default_rng(0), drop_frames=0.2)
    assert sum(len(o) == 0 for o in bad) > 0
    res = run_localization(Perceived(perceived.dataset, perceived.sequence, bad, perceived.profile), decoded,
                           particles=2000, seed=0)
    assert np.isfinite(res.metrics.ape_rmse_m) and res.metrics.ape_rmse_m < 0.5


def test_ape_matches_evo_and_same_seed_same_bytes(replica_full, tmp_path):
    from evo.core import metrics as evo_metrics
    from evo.tools import file_interface

    from ssrloc.mcl import write_trajectories

    perceived, decoded = replica_full
    a = run_localization(perceived, decoded, particles=500, seed=3)
    b = run_localization(perceived, decoded, particles=500, seed=3)
    pa, pb = write_trajectories(tmp_path / "a", a), write_trajectories(tmp_path / "b", b)
    assert [p.read_bytes() for p in pa] == [p.read_bytes() for p in pb]
    for fmt in ("tum", "kitti"):
        if fmt == "tum":
            ref = file_interface.read_tum_trajectory_file(str(tmp_path / "a.gt.tum"))
            est = file_interface.read_tum_trajectory_file(str(tmp_path / "a.est.tum"))
        else:
            ref = file_interface.read_kitti_poses_file(str(tmp_path / "a.gt.kitti"))
            est = file_interface.read_kitti_poses_file(str(tmp_path / "a.est.kitti"))
        m = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
        m.process_data((ref, est))
        ours = ape_rmse(np.asarray(ref.poses_se3), np.asarray(est.poses_se3))
        assert abs(m.get_statistic(evo_metrics.StatisticsType.rmse) - ours) < 1e-9
        assert abs(ours - a.metrics.ape_rmse_m) < 1e-5  # files are written with 9 significant digits


def test_rrd_contains_entity_paths(replica_full, tmp_path):
    from ssrloc.mcl.viz import ENTITY_PATHS

    perceived, decoded = replica_full
    rrd = tmp_path / "run.rrd"
    run_localization(perceived, decoded, particles=300, seed=0, rrd=str(rrd))
    from rerun.chunk import RrdReader

    paths = {str(p) for p in RrdReader(str(rrd)).store().schema().entity_paths()}
    for p in ENTITY_PATHS:
        assert f"/{p}" in paths, (p, sorted(paths))
