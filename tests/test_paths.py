"""Poses of any rig (`scene --path FILE --body-to-camera EXTRINSIC`) and runs that say when the map took no part."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ssrloc import DatasetError
from ssrloc.cli.main import main
from ssrloc.core.formats import read_extrinsic, read_replica_traj, read_trajectory_any

DATA = Path(__file__).resolve().parent.parent / "scenes" / "data"
EUROC, EUROC_CAM0 = DATA / "euroc_v101_gt.txt", DATA / "euroc_cam0_sensor.yaml"


def test_the_euroc_extrinsic_reads_and_a_non_rotation_is_refused(tmp_path):
    t = read_extrinsic(EUROC_CAM0)
    np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-12)
    assert t[0, 3] == pytest.approx(-0.0216401454975) and np.linalg.det(t[:3, :3]) == pytest.approx(1.0)
    flat = tmp_path / "t.txt"
    flat.write_text("\n".join(" ".join(map(str, row)) for row in t[:3]))  # the 3x4 form
    np.testing.assert_allclose(read_extrinsic(flat), t, atol=1e-12)
    for name, m in (("scaled", np.diag([2.0, 1.0, 1.0, 1.0])), ("mirror", np.diag([-1.0, 1.0, 1.0, 1.0])),
                    ("row", np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]]))):
        bad = tmp_path / f"{name}.txt"
        bad.write_text("\n".join(" ".join(map(str, row)) for row in m))
        with pytest.raises(DatasetError, match=f"{name}.txt"):
            read_extrinsic(bad)


def test_body_poses_with_the_extrinsic_give_an_upright_camera_and_the_scene_says_whose_poses(tmp_path, capsys):
    """EuRoC's file holds the MAV body's poses; taken as camera poses, the camera's 'up' (-y) lies in the floor
    plane, and the scene was built around a camera turned on its side (the flight tracked 3.75x worse than dead
    reckoning). With T_BS the camera is upright, and scene.json and the output say which frame the file held."""
    body, _ = read_trajectory_any(EUROC)
    cam, _ = read_trajectory_any(EUROC, read_extrinsic(EUROC_CAM0))
    assert abs(np.mean(-body[:, :3, 1], axis=0)[2]) < 0.1 and np.mean(-cam[:, :3, 1], axis=0)[2] > 0.9
    cut = tmp_path / "euroc120.txt"
    cut.write_text("".join(EUROC.read_text().splitlines(keepends=True)[:121]))  # header + 6 s of flight
    assert main(["scene", "--kind", "replica", "--objects", "16", "--path", str(cut), "--body-to-camera",
                 str(EUROC_CAM0), "--out", str(tmp_path / "s"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "poses of the body; camera = body @ body_from_camera" in out
    assert json.loads((tmp_path / "s" / "scene.json").read_text())["path_frame"].startswith("body")
    traj = read_replica_traj(tmp_path / "s" / "map" / "traj.txt")
    assert len(traj) == 120 and np.mean(-traj[:, :3, 1], axis=0)[2] > 0.9  # the rendered camera is upright
    assert main(["scene", "--kind", "replica", "--body-to-camera", str(EUROC_CAM0), "--out", str(tmp_path / "x")]) == 2
    assert "--body-to-camera" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_a_run_that_never_used_its_map_says_so(tmp_path, capsys):
    """An update gate that lets no update through (here: 100 m or a full turn of motion between updates) leaves the run
    on dead reckoning; its APE then says nothing of the map, and the output says so (without it: no note)."""
    data = tmp_path / "room"
    assert main(["scene", "--kind", "replica", "--seed", "4", "--objects", "20", "--frames", "40", "--out", str(data),
                 "--quiet"]) == 0
    assert main(["map", str(data), "--out", str(tmp_path / "m"), "--quiet"]) == 0
    assert main(["compress", str(tmp_path / "m"), "--method", "full", "--out", str(tmp_path / "f.ssrz"), "--quiet"]) == 0
    gate = tmp_path / "gate.toml"
    gate.write_text("[replica.filter]\nupdate_min_d = 100.0\nupdate_min_a = 6.28\n")
    base = ["localize", str(data), "--map", str(tmp_path / "f.ssrz"), "--mode", "tracking", "--particles", "200",
            "--json", "--quiet"]
    assert main(base + ["--profile", str(gate)]) == 0
    gated = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert gated["updated"] < 0.2 and "the map was hardly used" in (gated["note"] or "")
    assert main(base) == 0
    normal = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert normal["updated"] > 0.3 and "hardly used" not in (normal["note"] or "")


def _flight(tmp_path, extrinsic: bool):
    """30 s of the real EuRoC V1_01 flight (poses 900-1499, 13 m at 20 Hz) around a 40-object room: (dead
    reckoning, the full map's tracking run, its share of updated frames, of observations gated as unmapped)."""
    from helpers import perceived_of
    from ssrloc.compression import REFERENCE, from_bytes
    from ssrloc.experiments.compress import compress_map
    from ssrloc.experiments.localize import decode_map, run_localization
    from ssrloc.experiments.make_map import map_dataset
    from ssrloc.experiments.make_scene import make_dataset

    lines = EUROC.read_text().splitlines(keepends=True)
    cut = tmp_path / "flight.txt"
    cut.write_text(lines[0] + "".join(lines[1 + 900:1 + 1500]))
    ds = tmp_path / ("rig" if extrinsic else "body-as-camera")
    make_dataset(kind="replica", seed=11, objects=40, path=cut, out=ds,
                 body_to_camera=EUROC_CAM0 if extrinsic else None)
    omap, _ = map_dataset(dataset=ds, out=None)
    per = perceived_of(ds)
    full = decode_map(from_bytes(compress_map(object_map=omap, method=REFERENCE)[0]))
    dr = run_localization(per, full, seed=0, mode="tracking", observe=False).metrics
    res = run_localization(per, full, seed=0, mode="tracking")
    seen = sum(len(per.observations[i]) for i in res.frames)
    return dr, res.metrics, float(res.updated.mean()), float(res.gated.sum()) / max(seen, 1)


def test_a_real_mav_flight_tracks_no_worse_than_dead_reckoning_with_the_map_taking_part(tmp_path):
    """The regression of the real-trajectory suite for the EuRoC path: with the rig's extrinsic the full map tracks
    within 5 cm of dead reckoning (here far below it), the true pose inside the cloud's 95 % region on >= 90 % of
    frames, updates on >= 5 % of frames and <= 50 % of observations gated as unmapped. Without it (the body's poses
    taken as the camera's, what `--path` did with this file) the bounds fail: the test that tells them apart.
    Measured 2026-12-23 (2000 particles, seed 0): with the extrinsic dead reckoning 0.156 m, the full map 0.130 m,
    coverage 1.00, updates on 8.8 % of frames, 24 % of observations gated; without it 0.100 / 0.246 m, updates on
    1.2 %, 79 % gated."""
    dr, m, upd, unm = _flight(tmp_path, extrinsic=True)
    assert m.ape_rmse_m <= dr.ape_rmse_m + 0.05, (m.ape_rmse_m, dr.ape_rmse_m)
    assert m.coverage >= 0.9 and upd >= 0.05 and unm <= 0.5, (m.coverage, upd, unm)
    dr0, m0, upd0, unm0 = _flight(tmp_path, extrinsic=False)
    assert not (m0.ape_rmse_m <= dr0.ape_rmse_m + 0.05 and m0.coverage >= 0.9 and upd0 >= 0.05 and unm0 <= 0.5), \
        (m0.ape_rmse_m, dr0.ape_rmse_m, m0.coverage, upd0, unm0)


def test_the_desk_sweep_keeps_its_odometry_where_the_map_is_worse_than_it(tmp_path):
    """The regression of the real-trajectory suite for the TUM fr2_desk path (issue 51, item 2): around unseen room 3
    the odometry (dead reckoning 0.06 m over 8.5 m) is better than the map's own object positions, and the full map
    must not cost more than 6 cm. With the indoor filter's motion noise from the odometry's stated accuracy and its
    tempered updates (motion_scale 2, obs_weight 0.5) it does not; with the motion constants it costs more, and with
    the constants and independent updates (the filter before) it passes 5 cm. Measured 2026-12-25 with the rooms'
    sensor of stop 67 (2000 particles, seed 0 / 1): dead reckoning 0.060 / 0.052 m, the full map 0.114 / 0.108 m
    (coverage 1.00); the constants with tempering 0.124 / 0.128 m; the filter before 0.139 / 0.137 m; tempering off
    alone 0.129 / 0.131 m. The bound was 5 cm under the sensor before it (the full map 0.110 m); under
    efficientnet-lite0 itself the full map reads 0.123 m, +0.063 (benchmarks/sensor_filter_checks.py): the real
    CNN's map costs this path more than the simulated one's."""
    from dataclasses import replace

    from helpers import perceived_of
    from ssrloc.compression import REFERENCE, from_bytes
    from ssrloc.experiments.compress import compress_map
    from ssrloc.experiments.localize import decode_map, run_localization
    from ssrloc.experiments.make_map import map_dataset
    from ssrloc.experiments.make_scene import make_dataset

    make_dataset(kind="replica", seed=3, path=DATA / "tum_fr2_desk_orb.txt", out=tmp_path / "d")
    omap, _ = map_dataset(dataset=tmp_path / "d", out=None)
    per = perceived_of(tmp_path / "d")
    full = decode_map(from_bytes(compress_map(object_map=omap, method=REFERENCE)[0]))
    dr = run_localization(per, full, seed=0, mode="tracking", observe=False).metrics.ape_rmse_m
    m = run_localization(per, full, seed=0, mode="tracking").metrics
    assert m.ape_rmse_m <= dr + 0.06 and m.coverage >= 0.9, (m.ape_rmse_m, dr, m.coverage)
    prof = per.profile
    try:
        per.profile = replace(prof, filter=replace(prof.filter, motion_scale=None))
        constants = run_localization(per, full, seed=0, mode="tracking").metrics.ape_rmse_m
        per.profile = replace(prof, filter=replace(prof.filter, motion_scale=None, obs_weight=1.0))
        before = run_localization(per, full, seed=0, mode="tracking").metrics.ape_rmse_m
    finally:
        per.profile = prof
    assert constants > m.ape_rmse_m + 0.005 and before > dr + 0.05, (constants, before, m.ape_rmse_m, dr)
