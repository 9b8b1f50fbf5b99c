"""The simulated sensors do what scene.json says: odometry drift, gravity estimate, depth noise, detector
errors; each part switches off for ablation."""

import json

import numpy as np
import pytest

from ssrloc.core.geometry import camera_pose, split_yaw_tilt, tilt_from_gravity
from ssrloc.core.sensing import DepthNoise, DetectorNoise, OdometryNoise, Sensing, default_sensing
from ssrloc.core.types import SceneKind
from ssrloc.scenes.odometry import measured_gravity, noisy_depth, noisy_odometry, relative_motions
from ssrloc.scenes import SceneConfig, load_dataset, make_scene


def _walk(n=400, step=0.1, rng=None):
    """A level walk along a slow curve: (n, 4, 4) world_from_cam."""
    rng = rng or np.random.default_rng(0)
    yaw = np.cumsum(np.full(n, 0.01))
    xy = np.cumsum(np.column_stack([np.cos(yaw), np.sin(yaw)]) * step, axis=0)
    return np.stack([camera_pose(x, y, 1.5, a, rng.normal(0, 0.05), rng.normal(0, 0.05)) for (x, y), a in zip(xy, yaw)])


def _dead_reckon(rel):
    out = [np.eye(4)]
    for r in rel[1:]:
        out.append(out[-1] @ r)
    return np.stack(out)


def test_odometry_drifts_as_stated_and_switches_off():
    gt = _walk()
    ideal = noisy_odometry(gt, np.random.default_rng(0), OdometryNoise(enabled=False))
    np.testing.assert_allclose(ideal, relative_motions(gt), atol=1e-12)
    finals = []
    for s in range(20):
        dr = gt[0] @ _dead_reckon(noisy_odometry(gt, np.random.default_rng(s)))
        finals.append(np.linalg.norm(dr[-1, :3, 3] - gt[-1, :3, 3]))
    # 40 m walked: the default (2 % scale, 0.006 rad/m yaw bias) leaves metres of drift, never centimetres
    assert 0.5 < np.median(finals) < 10.0, finals


def test_gravity_estimate_gives_roll_and_pitch_within_its_noise():
    gt = _walk(200)
    _, _, tilt = split_yaw_tilt(gt)
    exact = tilt_from_gravity(measured_gravity(gt, np.random.default_rng(0), Sensing().gravity.__class__(enabled=False)))
    np.testing.assert_allclose(exact, tilt, atol=1e-9)
    noisy = tilt_from_gravity(measured_gravity(gt, np.random.default_rng(0)))
    ang = np.degrees(np.arccos(np.clip((np.trace(np.swapaxes(noisy, 1, 2) @ tilt, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert 0.05 < np.median(ang) < 2.0


@pytest.mark.parametrize("model,z,expect", [("kinect", 3.0, 0.0012 + 0.0019 * 2.6**2),
                                            ("stereo", 20.0, 20.0**2 * 0.3 / (359.0 * 0.54))])
def test_depth_noise_follows_its_model(model, z, expect):
    depth = np.full((200, 200), z, np.float32)
    out = noisy_depth(depth, np.random.default_rng(0), DepthNoise(model=model, dropout=0.02), 359.0)
    valid = out > 0
    assert abs((~valid).mean() - 0.02) < 0.01
    assert abs(out[valid].std() / expect - 1) < 0.1
    np.testing.assert_array_equal(noisy_depth(depth, np.random.default_rng(0), DepthNoise(enabled=False), 359.0), depth)


def test_scene_json_states_the_sensing_and_ideal_switches_it_off(small_replica, ideal_replica):
    real = json.loads((small_replica[1] / "scene.json").read_text())["sensing"]
    ideal = json.loads((ideal_replica[1] / "scene.json").read_text())["sensing"]
    assert real == default_sensing(SceneKind.REPLICA).to_json()
    assert all(part["enabled"] for part in real.values()) and not any(part["enabled"] for part in ideal.values())
    assert Sensing.from_json(real) == default_sensing(SceneKind.REPLICA)
    with pytest.raises(Exception, match="sensing.odometry.typo is unknown"):
        Sensing.from_json({"odometry": {"typo": 1}})
    seq = load_dataset(ideal_replica[1]).traversals["query"]
    np.testing.assert_allclose(seq.odom_prev_from_cur, relative_motions(seq.world_from_cam), atol=1e-6)


def test_sim_detector_errors_match_their_rates(small_replica):
    from ssrloc.mapping.segment import SimDetector, segment_gt

    root = small_replica[1]
    ds = load_dataset(root)
    frames = [ds.traversals[t][i] for t in ds.traversals for i in range(len(ds.traversals[t]))]
    n_gt = sum(len(segment_gt(f)) for f in frames)
    off = SimDetector(DetectorNoise(enabled=False), 0, "map")
    assert all(len(off(f)) == len(segment_gt(f)) for f in frames)
    fp = SimDetector(DetectorNoise(miss_rate=0, small_miss_rate=0, split_rate=0, merge_rate=0, mask_jitter_px=0,
                                   false_positives_per_frame=3.0), 0, "map")
    n_fp = sum(d.spurious for f in frames for d in fp(f))
    assert 1.5 * len(frames) < n_fp <= 3.5 * len(frames)
    miss = SimDetector(DetectorNoise(miss_rate=0.5, small_miss_rate=0, split_rate=0, merge_rate=0, mask_jitter_px=0,
                                     false_positives_per_frame=0), 0, "map")
    assert 0.3 < sum(len(miss(f)) for f in frames) / n_gt < 0.65
    # seeded per frame: the same detections however often and in whatever order the frames are read
    a = [[(d.gt_id, d.area) for d in fp(f)] for f in frames]
    b = [[(d.gt_id, d.area) for d in fp(f)] for f in reversed(frames)][::-1]
    assert a == b


def test_ablation_flags_make_an_ideal_scene():
    scene = make_scene("replica", 0, SceneConfig(objects=10, frames=4, ideal=("odometry", "depth")))
    assert not scene.sensing.odometry.enabled and not scene.sensing.depth.enabled
    assert scene.sensing.gravity.enabled and scene.sensing.detector.enabled
    with pytest.raises(Exception, match="^ideal: unknown sensor part"):
        make_scene("replica", 0, SceneConfig(objects=10, frames=4, ideal=("lidar",)))
