"""Particle filter: the compiled likelihood against references, modes, controls, APE (cross-checked with evo),
trajectories and rerun output."""

import numpy as np
import pytest

from helpers import decoded_of, perceived_of
from reference_kernel import observation_loglik_topk
from ssrloc.experiments.controls import geometry_only, oracle, shuffled
from ssrloc.experiments.localize import Perceived, run_localization
from ssrloc.mapping import corrupt_observations
from ssrloc.mcl import MCLConfig, ParticleFilter, systematic_resample
from ssrloc.mcl.kernel import associate
from ssrloc.mcl.metrics import ape_rmse, convergence_frame


@pytest.fixture(scope="module")
def replica_full(default_replica):
    root, omap, _ = default_replica
    return perceived_of(root), decoded_of(omap, "full", [1], 32)


def _random_filter(rng, n_map=300, m=32, particles=500, prior="softmax", **cfg):
    cent = rng.uniform(-20, 20, (n_map, 3))
    ext = rng.uniform(0.2, 2, (n_map, 3))
    match = rng.standard_normal((n_map, m)).astype(np.float32)
    match /= np.linalg.norm(match, axis=1, keepdims=True)
    pf = ParticleFilter(MCLConfig(particles=particles, prior=prior, tau_spread=None, **cfg), rng, cent, ext, match)
    pf.xyz = rng.uniform(-20, 20, (particles, 3))
    pf.yaw = rng.uniform(-np.pi, np.pi, particles)
    return pf, cent, ext, match


def test_systematic_resample_matches_filterpy(rng):
    from filterpy.monte_carlo import systematic_resample as fp

    w = rng.random(200); w /= w.sum()
    np.random.seed(7)
    expect = fp(w)

    class _G:  # the same uniform offset filterpy drew
        def __init__(self): np.random.seed(7); self.u = np.random.random()
        def random(self): return self.u
    np.testing.assert_array_equal(systematic_resample(w, _G()), expect)


def test_kernel_reproduces_the_first_wave_kernel(rng):
    """Distinct descriptors (every observation sparse), softmax prior: the numba kernel gives the first wave's
    float32 top-k likelihood to float32 tolerance."""
    pf, cent, ext, match = _random_filter(rng)
    obs = rng.uniform(-4, 4, (30, 3))
    q = match[rng.integers(len(match), size=30)] + 0.05 * rng.standard_normal((30, match.shape[1])).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    tilt = np.eye(3)
    ours = pf.observation_loglik(obs, q, tilt)
    assert (pf.last_association[1].sp_n > 0).all()  # the sparse path
    ref = observation_loglik_topk(pf.xyz, pf.yaw, pf.map_c, pf.map_sigma, match, obs, q, tilt)
    np.testing.assert_allclose(ours, ref, rtol=2e-6, atol=2e-3)


def test_dense_path_is_the_mixture_over_nearby_objects(rng):
    """Every descriptor equal (geometry-only): each observation is dense, and the kernel's likelihood equals a
    brute-force mixture over all map objects with the relative prior (a_jn = 1) up to the far-object cut."""
    pf, cent, ext, match = _random_filter(rng, n_map=200, particles=300, prior="relative")
    pf.map_match = np.ones((len(cent), 1), np.float32)
    obs = rng.uniform(-3, 3, (12, 3))
    q = np.ones((12, 1), np.float32)
    ours = pf.observation_loglik(obs, q, np.eye(3))
    assert (pf.last_association[1].sp_n == 0).all()  # the dense path
    c = pf.cfg
    g = obs  # tilt = I, and BODY_FROM_CV maps camera to body axes
    from ssrloc.core.geometry import BODY_FROM_CV

    g = obs @ BODY_FROM_CV[:3, :3].T
    cy, sy = np.cos(pf.yaw)[:, None], np.sin(pf.yaw)[:, None]
    w = np.stack([pf.xyz[:, 0:1] + cy * g[:, 0] - sy * g[:, 1], pf.xyz[:, 1:2] + sy * g[:, 0] + cy * g[:, 1],
                  pf.xyz[:, 2:3] + g[:, 2]], -1)  # (P, J, 3)
    sig = pf.map_sigma[None, :] + c.obs_sigma_range * np.linalg.norm(obs, axis=1)[:, None]  # (J, N)
    r2 = ((w[:, :, None, :] - cent[None, None]) ** 2).sum(-1)  # (P, J, N)
    comp = -0.5 * r2 / sig**2 - 3 * np.log(sig) - 1.5 * np.log(2 * np.pi)
    from scipy.special import logsumexp

    brute = np.logaddexp(logsumexp(comp, axis=2), c.outlier_logp).sum(1)
    np.testing.assert_allclose(ours, brute, atol=5e-3 * len(obs))


def test_dense_candidates_walk_gives_the_cell_walks_bits(rng, monkeypatch):
    """Look-alike groups (every observation dense, 12 candidates each) in a crowded map: the kernel walks each
    observation's candidates instead of the ~100+ objects of the cells around its landing point, and gives the
    very bits of the cell walk (forced here by candidate lists that claim to be longer than any cell block)."""
    import ssrloc.mcl.filter as mf

    pf, cent, ext, _ = _random_filter(rng, n_map=600, particles=400, prior="relative", obs_box=0.5)
    groups = rng.standard_normal((50, 16)).astype(np.float32)
    pf.map_match = (groups / np.linalg.norm(groups, axis=1, keepdims=True))[np.arange(600) % 50]
    obs = rng.uniform(-3, 3, (15, 3))
    q = pf.map_match[rng.integers(600, size=15)]
    fast = pf.observation_loglik(obs, q, np.eye(3))
    assoc = pf.last_association[1]
    assert (assoc.sp_n == 0).all() and (np.isfinite(assoc.dense_la).sum(1) == 12).all()
    gr = pf.grid
    counts = np.diff(gr.start).reshape(gr.shape)
    assert counts.sum() == 600 and np.median(counts) * 9 > 12  # the cell walk would visit far more objects
    monkeypatch.setattr(mf, "dense_candidates", lambda grid, la: (np.arange(len(la) + 1, dtype=np.int64) * 10**9,
                                                                  np.zeros(0, np.int64)))
    walk = pf.observation_loglik(obs, q, np.eye(3))
    np.testing.assert_array_equal(fast, walk)
    assert np.isfinite(fast).all() and np.ptp(fast) > 1.0  # particles are told apart, not all at the outlier floor


def test_unmapped_gate_needs_a_look_alike_near_and_widens_with_the_cloud():
    """ParticleFilter.mapped: an observation 5.5 m ahead lands 0.5 m from the one map object that looks like it.
    A tight cloud (every particle at the estimate) gates it at 0.3 m; a cloud spread in yaw (±0.1 rad: its landing
    points spread ~0.5 m) widens the gate to keep it; an object of another class right where it lands does not
    count as its look-alike."""
    cent = np.array([[5.0, 0.0, 0.0], [5.5, 0.05, 0.0]])
    match = np.array([[1.0, 0.0], [0.0, 1.0]], np.float32)  # object 0 looks like the observation, object 1 does not
    pf = ParticleFilter(MCLConfig(particles=400, tau_spread=None), np.random.default_rng(0), cent,
                        np.full((2, 3), 0.1), match)
    obs = np.array([[0.0, 0.0, 5.5]])  # OpenCV camera frame: 5.5 m ahead
    q = np.array([[1.0, 0.0]], np.float32)
    pf.xyz, pf.yaw = np.zeros((400, 3)), np.zeros(400)
    assert not pf.mapped(obs, q, np.eye(3), np.zeros(3), 0.0, 0.3, 1.0, 0.1)[0]
    assert pf.mapped(obs, q, np.eye(3), np.zeros(3), 0.0, 0.6, 1.0, 0.1)[0]  # a wider fixed gate reaches it
    pf.yaw = np.random.default_rng(1).uniform(-0.1, 0.1, 400)
    assert pf.mapped(obs, q, np.eye(3), np.zeros(3), 0.0, 0.3, 1.0, 0.1)[0]
    assert not pf.mapped(obs, q, np.eye(3), np.zeros(3), 0.0, 0.3, 0.0, 0.1)[0]  # without the spread term


def test_association_candidates():
    sim = np.array([[0.9, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1], [0.5] * 7, [0.5] * 7])
    a = associate(sim, tau=0.05, top_k=3)
    assert a.sp_n[0] == 3 and a.sp_idx[0, np.argmax(a.sp_logprior[0])] == 0 and a.sp_logprior[0].max() == 0.0
    # an observation that matches nothing as well as the frame's others do is discounted towards the outlier
    b = associate(np.array([[0.9, 0.1, 0.1], [0.8, 0.1, 0.1], [0.2, 0.1, 0.1]]), tau=0.05, top_k=3)
    assert b.sp_logprior[2].max() == pytest.approx((0.2 - 0.8) / 0.05)
    assert a.sp_n[1] == 0 and np.all(a.dense_la[a.dense_row[1]] == 0.0)  # ambiguous: dense, relative prior 1


@pytest.mark.parametrize("logw", [0.0, -4.0])
def test_injected_particles_carry_the_inject_logweight(logw):
    """When the short-term likelihood collapses, augmented MCL injects particles after resampling; with
    inject_logweight they start that much lighter than the survivors (0: plain augmented MCL, all equal)."""
    rng = np.random.default_rng(5)
    pf, _, _, match = _random_filter(rng, particles=400, inject_logweight=logw)
    pf.logw = np.log(np.r_[0.9, np.full(399, 0.1 / 399)])  # a degenerate posterior: resampling is due
    pf.w_slow, pf.w_fast = 1.0, 0.0  # a collapsed short-term likelihood average: inject the maximum share
    info = pf.update(np.zeros((0, 3)), np.zeros((0, match.shape[1]), np.float32), np.eye(3))
    assert 0.1 * 400 < info["injected"] < 0.3 * 400  # max_inject 0.2, binomial
    w = np.sort(np.unique(np.round(pf.logw, 9)))
    if logw == 0.0:
        assert len(w) == 1
    else:
        assert len(w) == 2 and w[1] - w[0] == pytest.approx(4.0, abs=1e-6)
        assert (np.round(pf.logw, 9) == w[0]).sum() == info["injected"]
    np.testing.assert_allclose(np.exp(pf.logw).sum(), 1.0, rtol=1e-9)


@pytest.mark.parametrize("share", [0.0, 0.3, 1.0])
def test_planar_vertical_motion_noise_is_the_stated_share_of_the_horizontal(share):
    """A planar filter's height follows odometry; planar_z_noise lets it diffuse (so observations can correct
    the odometry's vertical drift) with that share of the horizontal motion noise: σ_t = 0.08 × 1 m + 0.01."""
    pf, _, _, _ = _random_filter(np.random.default_rng(2), particles=20000, planar=True, planar_z_noise=share)
    pf.xyz[:], pf.yaw[:] = 0.0, 0.0
    odom = np.eye(4)
    odom[2, 3] = 1.0  # 1 m forward along the camera's optical axis (horizontal for an untilted camera)
    pf.predict(odom, np.eye(3), np.eye(3))
    sig_t = 0.08 * 1.0 + 0.01
    assert pf.xyz[:, 0].mean() == pytest.approx(1.0, abs=0.01) and pf.xyz[:, 1].std() == pytest.approx(sig_t, rel=0.05)
    assert pf.xyz[:, 2].std() == pytest.approx(share * sig_t, rel=0.05, abs=1e-12)


def test_convergence_frame_definition():
    ok = np.array([0, 0, 1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1], bool)
    assert convergence_frame(ok) == 2  # one relapse in 20 frames is within the 95 % rule
    assert convergence_frame(np.zeros(10, bool)) == -1


def test_tracking_beats_dead_reckoning_and_needs_the_descriptors(replica_full):
    """Tracking on the default room: the full map beats odometry alone by 3x (measured 2026-12-25: 0.101 vs 1.09 m)
    and does worse when the map's descriptors are shuffled among its objects: by 1.5x on the mean of filter seeds 0 / 1
    (each shuffled by its seed). Measured (benchmarks/sensor_filter_checks.py, seeds 0 / 1 / 2 / 3, shuffled over
    full): the rooms' sensor of stop 67 1.65 / 1.94 / 2.05 / 1.81, the sensor before it 2.27 / 1.99 / 1.52 / 2.92,
    efficientnet-lite0 27.5 (the cloud lost) / 1.45 / 1.60 / 2.22: one seed's 2x, the bound before, was a draw."""
    perceived, decoded = replica_full
    full = [run_localization(perceived, decoded, particles=2000, seed=s, mode="tracking").metrics for s in (0, 1)]
    odo = run_localization(perceived, decoded, particles=2000, seed=0, mode="tracking", observe=False).metrics
    shuf = [run_localization(perceived, shuffled(decoded, np.random.default_rng(s)), particles=2000, seed=s,
                             mode="tracking").metrics for s in (0, 1)]
    assert full[0].ape_rmse_m <= odo.ape_rmse_m / 3, (full[0].ape_rmse_m, odo.ape_rmse_m)
    assert min(m.success_rate for m in full) >= 0.9
    ratio = np.mean([s.ape_rmse_m / f.ape_rmse_m for s, f in zip(shuf, full)])
    assert ratio > 1.5, [(s.ape_rmse_m, f.ape_rmse_m) for s, f in zip(shuf, full)]


def test_global_converges_with_descriptors_and_fails_without(replica_full):
    perceived, decoded = replica_full
    full = [run_localization(perceived, decoded, particles=2000, seed=s, mode="global").metrics for s in (0, 1)]
    geo = [run_localization(perceived, geometry_only(decoded), particles=2000, seed=s, mode="global").metrics
           for s in (0, 1)]
    assert all(m.converged and m.convergence_frame <= 30 for m in full), [m.convergence_frame for m in full]
    assert np.mean([m.success_rate for m in geo]) < np.mean([m.success_rate for m in full]) - 0.2


def test_oracle_control_is_one_hot_by_ground_truth_and_refuses_descriptors():
    decoded = type("D", (), {"centroids": np.zeros((4, 3)), "extents": np.ones((4, 3)), "captions": ["a"] * 4})()
    o = oracle(decoded, np.array([5, 7, -1, 5]))  # object 2 spurious, objects 0 and 3 one instance split in two
    np.testing.assert_array_equal(o.match, [[1, 0], [0, 1], [0, 0], [1, 0]])
    q = o.truth_query(np.array([7, 3, -1, 5, 5, 7]))  # instance 3 is not in the map, -1 unknown
    np.testing.assert_array_equal(q, [[0, 1], [0, 0], [0, 0], [1, 0], [1, 0], [0, 1]])
    a = associate(q @ o.match.T, tau=0.05, top_k=8)  # the filter's own candidate rule (relative prior)
    w = np.zeros((6, 4))
    np.put_along_axis(w, a.sp_idx, np.exp(a.sp_logprior), 1)
    np.testing.assert_allclose(w[0], [0, 1, 0, 0], atol=1e-8)  # its own object weighs 1, every other nothing
    np.testing.assert_allclose(w[3], [1, 0, 0, 1], atol=1e-8)  # both halves of a split instance
    assert w[1].max() < 1e-8 and w[2].max() < 1e-8  # an unmapped or unknown instance weighs as an outlier
    with pytest.raises(TypeError, match="ground-truth"):
        o.query(np.zeros((1, 2), np.float32), None)
    with pytest.raises(ValueError, match="no ground-truth"):
        oracle(decoded, np.full(4, -1))
    with pytest.raises(ValueError, match="3 ground-truth ids for a map of 4"):
        oracle(decoded, np.array([1, 2, 3]))


def test_oracle_localizes_globally_where_geometry_alone_does_not(default_replica, replica_full):
    """The ideal descriptor in global mode on the default room, 500 particles: it converges and succeeds beside
    geometry-only; an oracle whose map ids are rolled by one (every association wrong) does not. Measured over
    seeds 0, 1: oracle success 1.00 (converged at frame 0), geometry-only 0.63, rolled 0.03."""
    _, omap, _ = default_replica
    perceived, decoded = replica_full
    gt = np.array([o.gt_id if o.gt_id is not None else -1 for o in omap.objects])
    runs = {name: [run_localization(perceived, m, particles=500, seed=s, mode="global").metrics for s in (0, 1)]
            for name, m in (("oracle", oracle(decoded, gt)), ("rolled", oracle(decoded, np.roll(gt, 1))),
                            ("geometry", geometry_only(decoded)))}
    success = {k: np.mean([m.success_rate for m in v]) for k, v in runs.items()}
    assert all(m.converged and m.convergence_frame <= 10 for m in runs["oracle"]), success
    assert success["oracle"] >= 0.97 and success["oracle"] > success["geometry"] + 0.2, success
    assert success["rolled"] < 0.5, success


def test_kidnapped_robot_recovers(replica_full):
    perceived, decoded = replica_full
    ok = 0
    for s in range(4):
        m = run_localization(perceived, decoded, particles=2000, seed=s, mode="kidnapped").metrics
        assert m.from_frame > 0
        ok += m.converged and m.frames_to_converge <= 40
    assert ok >= 3, ok


def test_outliers_and_empty_frames_do_not_break_tracking(replica_full):
    perceived, decoded = replica_full
    bad = corrupt_observations(perceived.observations, 0.3, np.random.default_rng(0), drop_frames=0.2)
    assert sum(len(o) == 0 for o in bad) > 0
    res = run_localization(Perceived(perceived.dataset, perceived.sequence, bad, perceived.profile), decoded,
                           particles=2000, seed=0, mode="tracking")
    assert np.isfinite(res.metrics.ape_rmse_m) and res.metrics.ape_rmse_m < 0.5


def test_ape_matches_evo_and_same_seed_same_bytes(replica_full, tmp_path):
    from evo.core import metrics as evo_metrics
    from evo.tools import file_interface

    from ssrloc.mcl import write_trajectories

    perceived, decoded = replica_full
    a = run_localization(perceived, decoded, particles=500, seed=3, mode="tracking")
    b = run_localization(perceived, decoded, particles=500, seed=3, mode="tracking")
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
        assert abs(ours - a.metrics.ape_rmse_m) < 1e-5  # files are written with 10 significant digits


def test_rrd_has_entities_blueprint_and_encoded_images(small_replica, tmp_path):
    from rerun.chunk import RrdReader

    from ssrloc.mcl.viz import ENTITY_PATHS

    root = small_replica[1]
    perceived = perceived_of(root)
    from ssrloc.experiments.make_map import map_dataset

    omap, _ = map_dataset(dataset=root, out=None)
    rrd = tmp_path / "run.rrd"
    run_localization(perceived, decoded_of(omap, "full", [1], 32), particles=300, seed=0, mode="tracking", rrd=str(rrd))
    paths = {str(p) for p in RrdReader(str(rrd)).store().schema().entity_paths()}
    for p in ENTITY_PATHS:
        assert f"/{p}" in paths, (p, sorted(paths))
    # the image is the dataset's own JPEG bytes, not re-encoded pixels
    jpeg = (root / "query" / "results" / "frame000000.jpg").read_bytes()
    assert jpeg[:200] in rrd.read_bytes()


def test_a_run_is_the_same_whatever_the_callers_blas_threads(default_replica):
    """The filter's products run on one BLAS thread inside `localize`: a global run on the default room gives the
    same estimates bit for bit whether its caller's BLAS pool has one thread (eval's workers) or two (eval's serial
    runner, `localize`). Without the limit a third of this run's poses differed (and room 100's APE read 0.0798 m at
    one thread, 0.0802 m at two), and an eval's serial and --workers results disagreed in p95 on room 3 (0.2172 vs
    0.2185 m)."""
    from threadpoolctl import threadpool_limits

    root, omap, _ = default_replica
    per, dec = perceived_of(root), decoded_of(omap, "full", [1], 32)
    runs = []
    for threads in (1, 2):
        with threadpool_limits(threads, user_api="blas"):
            runs.append(run_localization(per, dec, particles=2000, seed=0, mode="global").estimate)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_motion_noise_follows_the_odometrys_stated_accuracy(default_replica):
    from dataclasses import replace

    from ssrloc.core.sensing import OdometryNoise
    from ssrloc.mcl.filter import motion_from_odometry
    from ssrloc.scenes import load_dataset

    odo = OdometryNoise(trans_per_m=0.02, trans_floor_m=0.002, rot_per_rad=0.02, rot_per_m=0.002, rot_floor_rad=0.001,
                        scale_bias_sigma=0.02, yaw_bias_sigma_rad_per_m=0.006, yaw_bias_walk=0.002, yaw_scale_sigma=0.01)
    cfg, src = motion_from_odometry(MCLConfig(motion_scale=2.0), odo)
    got = (cfg.motion_trans_per_m, cfg.motion_trans_floor_m, cfg.motion_rot_per_rad, cfg.motion_rot_per_m,
           cfg.motion_rot_floor_rad)
    np.testing.assert_allclose(got, (0.08, 0.004, 0.06, 0.02, 0.002), rtol=1e-12)
    assert "2 x" in src
    # not stated, or not asked for: the constants, and the source says which
    base = MCLConfig(motion_scale=2.0)
    assert motion_from_odometry(base, None) == (base, "the filter's constants (the odometry states no accuracy)")
    assert motion_from_odometry(MCLConfig(), odo)[0] == MCLConfig()
    with pytest.raises(ValueError, match="motion_scale"):
        MCLConfig(motion_scale=0.0)
    # a generated dataset states its odometry's accuracy (scene.json), and a run says where its noise came from
    root, omap, _ = default_replica
    seq = load_dataset(root).traversal(None, "query")
    assert seq.odometry_noise == load_dataset(root).truth.sensing.odometry
    perceived = perceived_of(root)
    decoded = decoded_of(omap, "full", [1], 32)
    prof = perceived.profile
    perceived.profile = replace(prof, filter=replace(prof.filter, motion_scale=3.0))
    try:
        res = run_localization(perceived, decoded, particles=300, seed=0, mode="tracking")
    finally:
        perceived.profile = prof
    assert res.motion_source == "3 x the odometry's stated accuracy"
    perceived.profile = replace(prof, filter=replace(prof.filter, motion_scale=None))
    try:
        const = run_localization(perceived, decoded, particles=300, seed=0, mode="tracking")
    finally:
        perceived.profile = prof
    assert const.motion_source == "the filter's constants"
    assert not np.array_equal(res.estimate, const.estimate)


def test_the_estimate_waits_out_look_alikes_but_follows_a_cloud_that_left_its_mode():
    """ModeTracker: locked onto mode A, a mode B 5 m away that leads while A keeps 30 % of the weight is followed only
    after switch_s; once A holds less than `lost` of the weight (the cloud moved: a kidnapped robot) B is followed at
    once; with lost = 0 the estimate stays at A for switch_s although no particle is left there."""
    from ssrloc.mcl.estimate import ModeTracker

    rng = np.random.default_rng(0)
    a = np.array([0.0, 0.0, 1.4]) + rng.normal(0, 0.05, (200, 3))
    b = np.array([5.0, 0.0, 1.4]) + rng.normal(0, 0.05, (200, 3))
    xyz, yaw = np.vstack([a, b]), np.zeros(400)
    at_a, split, moved = (np.r_[np.ones(200), np.zeros(200)], np.r_[np.full(200, 0.3), np.full(200, 0.7)],
                          np.r_[np.zeros(200), np.ones(200)])
    for lost, at_once in ((0.05, True), (0.0, False)):
        tr = ModeTracker(0.5, switch_s=3.0, lost=lost)
        pos, _ = tr.estimate(0.0, xyz, yaw, at_a / at_a.sum(), None)  # locked onto A
        assert abs(pos[0]) < 0.1
        pos, _ = tr.estimate(0.1, xyz, yaw, split / split.sum(), (pos, 0.0))  # B leads, A keeps 30 %: wait
        assert abs(pos[0]) < 0.1
        pos, _ = tr.estimate(0.2, xyz, yaw, moved / moved.sum(), (pos, 0.0))  # A is empty
        assert (abs(pos[0] - 5.0) < 0.1) == at_once, (lost, pos)
        assert tr.lost_switches == int(at_once)  # counted: a switch of this kind in tracking is a false kidnap alarm
        pos, _ = tr.estimate(3.3, xyz, yaw, moved / moved.sum(), (pos, 0.0))  # after switch_s: B either way
        assert abs(pos[0] - 5.0) < 0.1


def test_the_kidnap_detector_fires_on_a_moved_cloud_only_and_leaves_a_quiet_run_bit_for_bit(rng):
    """Observations of a known pose: a cloud around that pose keeps the CUSUM at 0 (the fitted poses elsewhere explain
    the frame no better); the same cloud moved 6 m has it pass kidnap_llr at the first frame and re-seeds every
    particle but the kept share, which the frame then puts back at the pose. Without a re-seed the detector draws
    only from its own generator: the particles are those of a filter without it, bit for bit."""
    from ssrloc.core.geometry import BODY_FROM_CV

    n_map = 60
    cent = np.column_stack([rng.uniform(-8, 8, (n_map, 2)), rng.uniform(0.3, 1.5, n_map)])
    ext = np.full((n_map, 3), 0.4)
    match = rng.standard_normal((n_map, 32)).astype(np.float32)
    match /= np.linalg.norm(match, axis=1, keepdims=True)
    pose = np.array([0.5, -1.0, 1.4])
    seen = np.flatnonzero(np.linalg.norm(cent[:, :2] - pose[:2], axis=1) < 5)[:8]
    cam = (cent[seen] - pose) @ BODY_FROM_CV[:3, :3]  # yaw 0, level camera: world = body_from_cv · cam + pose
    tilt = np.eye(3)
    base = dict(particles=1000, tau_spread=None, kidnap_hypotheses=200, kidnap_llr=25.0, reseed_keep=0.1)
    runs = {}
    for name, offset in (("here", 0.0), ("moved", 6.0)):
        for hyp in (200, 0):
            pf = ParticleFilter(MCLConfig(**{**base, "kidnap_hypotheses": hyp}), np.random.default_rng(1), cent, ext, match)
            pf.init_tracking(np.block([[np.eye(3) @ BODY_FROM_CV[:3, :3], (pose + [offset, 0, 0])[:, None]],
                                       [np.zeros((1, 3)), np.ones((1, 1))]]))
            info = pf.update(cam, match[seen], tilt)
            runs[name, hyp] = (info, pf.xyz.copy(), pf.estimate()[0])
    assert not runs["here", 200][0]["reseeded"]
    assert np.array_equal(runs["here", 200][1], runs["here", 0][1])  # quiet: the same particles, bit for bit
    info, xyz, est = runs["moved", 200]
    assert info["reseeded"] and not runs["moved", 0][0]["reseeded"]
    assert np.linalg.norm(est[:2] - pose[:2]) < 0.3, est  # re-seeded and weighed on the same frame: back at the pose
    assert np.linalg.norm(runs["moved", 0][2][:2] - pose[:2]) > 4  # without the detector the estimate stays moved


def test_a_kidnapped_robot_is_re_seeded_with_no_false_alarm(replica_full):
    """The rooms' profile detects the kidnapping: every run re-seeds within 3 updates of the jump and fixes within 10
    frames, and no re-seed fires while the estimate was right (false_reseeds), in tracking neither."""
    perceived, decoded = replica_full
    for s in range(2):
        r = run_localization(perceived, decoded, particles=2000, seed=s, mode="kidnapped")
        jump = r.metrics.from_frame
        first = np.flatnonzero(r.reseeded)
        assert len(first) and first[0] >= jump and r.updated[jump:first[0] + 1].sum() <= 3, (jump, first)
        assert r.false_reseeds == 0 and r.metrics.converged and r.metrics.frames_to_converge <= 10, r.metrics
        t = run_localization(perceived, decoded, particles=2000, seed=s, mode="tracking")
        assert t.reseeds == 0


def test_a_kidnapped_car_is_re_seeded_by_the_scout(default_kitti):
    """Streets: single frames do not tell a carried-off cloud from the true place, the scout's summed evidence does
    (the street profile: kidnap_scout). A kidnapped run on the default street is re-seeded after the jump, never
    before it, and is localized again (within the success threshold) for most of the rest; without the scout the
    same run never recovers. Tracking: no re-seed."""
    from dataclasses import replace

    root, omap, _ = default_kitti
    perceived, decoded = perceived_of(root), decoded_of(omap, "full", [1], 32)
    r = run_localization(perceived, decoded, particles=2000, seed=0, mode="kidnapped")
    jump = r.metrics.from_frame
    assert r.reseeds >= 1 and r.false_reseeds == 0 and np.flatnonzero(r.reseeded)[0] >= jump
    assert r.metrics.success_rate >= 0.8, r.metrics
    off = Perceived(perceived.dataset, perceived.sequence, perceived.observations,
                    replace(perceived.profile, filter=replace(perceived.profile.filter, kidnap_scout=0)))
    assert run_localization(off, decoded, particles=2000, seed=0, mode="kidnapped").metrics.success_rate < 0.5
    assert run_localization(perceived, decoded, particles=2000, seed=0, mode="tracking").reseeds == 0
