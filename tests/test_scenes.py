import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from ssrloc import DatasetError
from ssrloc.core import formats as fmt
from ssrloc.core.camera import REPLICA_DEPTH_SCALE, WORLD_FROM_KITTI
from ssrloc.core.geometry import backproject, camera_pose, compose_yaw_tilt, invert, split_yaw_tilt, transform_points
from ssrloc.scenes import SceneConfig, load_dataset, make_scene, write_scene


def _tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode()); h.update(p.read_bytes())
    return h.hexdigest()


def test_yaw_tilt_round_trip(rng):
    poses = np.stack([camera_pose(*rng.normal(size=3), rng.uniform(-3, 3), rng.normal(0, 0.3), rng.normal(0, 0.2)) for _ in range(20)])
    pos, yaw, tilt = split_yaw_tilt(poses)
    np.testing.assert_allclose(compose_yaw_tilt(pos, yaw, tilt), poses, atol=1e-12)
    np.testing.assert_allclose(invert(poses) @ poses, np.broadcast_to(np.eye(4), poses.shape), atol=1e-12)


def _groups(scene):
    from collections import defaultdict

    g = defaultdict(list)
    for o in scene.objects:
        if o.group:
            g[o.group].append(o)
    return g


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_room_holds_about_90_objects_in_look_alike_groups(seed):
    scene = make_scene("replica", seed)
    assert 60 <= len(scene.objects) <= 120
    assert len({o.cls for o in scene.objects}) >= 8
    groups = [m for m in _groups(scene).values() if len(m) >= 3]
    for members in groups:  # a group shares class, colour and material
        assert len({(o.cls, o.colour, o.material) for o in members}) == 1
    assert sum(len(m) for m in groups) >= 0.3 * len(scene.objects)
    # nothing stands on the camera's path
    from scipy.spatial import cKDTree

    cams = np.vstack([t.world_from_cam[:, :2, 3] for t in scene.traversals])
    d, _ = cKDTree(cams).query(np.array([o.position[:2] for o in scene.objects]))
    assert d.min() > 0.4


def test_apartment_has_connected_rooms_and_a_mirror_pair():
    scene = make_scene("apartment", 0, SceneConfig(objects=60))
    rooms = scene.extra["rooms"]
    assert len(rooms) >= 2 and rooms[0]["type"] == rooms[1]["type"]
    # room 1 mirrors room 0: for each object of room 0, a look-alike at the mirrored position in room 1
    c0, c1 = np.array(rooms[0]["centre"]), np.array(rooms[1]["centre"])
    a = [o for o in scene.objects if abs(o.position[0] - c0[0]) < rooms[0]["size"][0] / 2]
    b = np.array([o.position[:2] for o in scene.objects if abs(o.position[0] - c1[0]) < rooms[1]["size"][0] / 2])
    mirrored = np.array([[c1[0] - (o.position[0] - c0[0]), o.position[1]] for o in a])
    assert np.median(np.min(np.linalg.norm(mirrored[:, None] - b[None], axis=2), axis=1)) < 1e-3  # centres rounded to 0.1 mm
    # the camera walks through every room
    xs = scene.traversals[0].world_from_cam[:, 0, 3]
    assert all(np.any(np.abs(xs - r["centre"][0]) < r["size"][0] / 2 - 1.0) for r in rooms)


def test_street_window_and_whole_kitti_path():
    s500 = make_scene("kitti", 0)
    assert s500.traversals[0].length_m >= 500 - 1
    assert len(s500.objects) / s500.traversals[0].length_m >= 0.25  # street-like density, both sides
    whole = make_scene("kitti", 0, SceneConfig(length_m=float("inf")))
    assert len(whole.traversals[0].world_from_cam) == (4541 + 1) // 2
    assert len(whole.objects) >= 2000
    groups = [m for m in _groups(whole).values() if len(m) >= 3]
    assert sum(len(m) for m in groups) >= 0.3 * len(whole.objects)  # the same cars, poles, trees again and again


def test_write_read_round_trip(ideal_replica):
    scene, root = ideal_replica
    ds = load_dataset(root)
    assert list(ds.traversals) == ["map", "query"]
    for trav in scene.traversals:
        seq = ds.traversals[trav.name]
        np.testing.assert_allclose(seq.world_from_cam, trav.world_from_cam, atol=1e-8)
        np.testing.assert_allclose(seq.K, scene.K, atol=1e-8)
        from ssrloc.scenes.render import Renderer

        r = Renderer(scene)
        for i in (0, len(seq) - 1):
            f = seq[i]
            ref = r.render(trav.world_from_cam[i], scene.K, scene.width, scene.height)
            np.testing.assert_array_equal(f.instance_id, ref.instance_id)
            assert np.abs(f.depth_m - ref.depth_m).max() <= 0.5 / REPLICA_DEPTH_SCALE + 1e-6
            assert f.rgb.shape == (scene.height, scene.width, 3)


@pytest.mark.parametrize("kind,seed,step", [("replica", 0, 40), ("kitti", 0, 60)])
def test_compiled_shading_gives_the_numpy_frames_byte_for_byte(kind, seed, step):
    """The renderer's compiled per-pixel pass (scenes/render.py::_shade) against the numpy formulation it replaced
    (tests/reference_render.py): the same RGB, depth and instance bytes on frames that show every texture pattern
    (stripes, checker, grain), plain surfaces and misses (sky)."""
    from reference_render import render_numpy

    from ssrloc.scenes.render import Renderer

    scene = make_scene(kind, seed, SceneConfig())
    r = Renderer(scene)
    pattern_of = {o.id: o.pattern for o in scene.objects}
    seen = set()
    for trav in scene.traversals:
        for pose in trav.world_from_cam[::step]:
            a = r.render(pose, scene.K, scene.width, scene.height)
            b = render_numpy(r, pose, scene.K, scene.width, scene.height)
            for x, y in ((a.rgb, b.rgb), (a.depth_m, b.depth_m), (a.instance_id, b.instance_id)):
                assert x.dtype == y.dtype and np.array_equal(x, y)
            seen |= {pattern_of[i] for i in np.unique(a.instance_id).tolist() if i in pattern_of}
            seen |= {"sky"} if (a.depth_m == 0).any() else set()
    assert {"plain", "stripes", "checker", "grain", "sky"} <= seen, seen


@pytest.mark.parametrize("shape,dtype", [((1, 1), np.uint8), ((7, 5), np.uint8), ((6, 9, 3), np.uint8),
                                         ((4, 3, 4), np.uint8), ((5, 8), np.uint16), ((1, 13), np.uint16)])
def test_png_writer_round_trips_through_pillow(shape, dtype, rng):
    """The scenes' PNG writer: Pillow (every dataset reader here) decodes exactly the pixels written, 16-bit
    included (big-endian rows, the Up filter's modulo arithmetic across rows); other images are refused."""
    import io

    from PIL import Image

    from ssrloc.core.images import png_bytes

    a = rng.integers(0, np.iinfo(dtype).max, shape, endpoint=True).astype(dtype)
    a.flat[0], a.flat[-1] = np.iinfo(dtype).max, 0
    with Image.open(io.BytesIO(png_bytes(a))) as im:
        back = np.asarray(im)
    assert back.dtype == dtype and back.shape == a.shape and np.array_equal(back, a)
    for bad in (a.astype(np.float32), a.astype(np.int16), a[..., None, None], a[:0]):
        with pytest.raises(ValueError, match="png_bytes"):
            png_bytes(bad)


def test_kitti_write_read_round_trip(tmp_path):
    scene = make_scene("kitti", 1, SceneConfig(frames=12, kitti_start=500))
    write_scene(scene, tmp_path / "k")
    ds = load_dataset(tmp_path / "k")
    for trav in scene.traversals:  # 10 significant digits on disk, poses ~250 m from the origin
        np.testing.assert_allclose(ds.traversals[trav.name].world_from_cam, trav.world_from_cam, atol=1e-5)
    # real KITTI conventions: every poses file starts at the identity; Tr is a real velodyne calibration
    for seq in ("00", "01"):
        np.testing.assert_allclose(fmt.read_kitti_poses(tmp_path / "k" / "poses" / f"{seq}.txt")[0], np.eye(4), atol=1e-9)
    tr = [ln for ln in (tmp_path / "k" / "sequences" / "00" / "calib.txt").read_text().splitlines() if ln.startswith("Tr:")]
    assert len(tr) == 1 and not np.allclose(np.array(tr[0].split()[1:], float).reshape(3, 4)[:, :3], np.eye(3))
    f = ds.traversals["query"][2]
    assert np.abs(f.depth_m[f.depth_m > 0]).max() <= scene.max_depth_m * 1.5


def test_backprojection_recovers_surface(ideal_replica):
    """Mask + depth + pose back-projects onto the object's mesh within one voxel (0.025 m), with ideal depth."""
    import open3d as o3d

    from ssrloc.mapping.segment import _bbox

    scene, root = ideal_replica
    f = load_dataset(root).traversals["map"][3]
    ids, counts = np.unique(f.instance_id[f.instance_id > 0], return_counts=True)
    checked = 0
    for oid in ids[np.argsort(-counts)][:4]:
        pts = transform_points(f.world_from_cam, backproject(f.depth_m, f.K, f.instance_id == oid))
        mesh = scene.object(int(oid)).mesh
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
        dist = rs.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        assert np.percentile(dist, 95) < 0.025, (oid, np.percentile(dist, 95))
        # the detection's box alone gives the same points in the same order (perception reads only the box)
        r0, c0, r1, c1 = _bbox(f.instance_id == oid)
        crop = backproject(f.depth_m[r0:r1, c0:c1], f.K, (f.instance_id == oid)[r0:r1, c0:c1], origin=(r0, c0))
        assert np.array_equal(crop, backproject(f.depth_m, f.K, f.instance_id == oid))
        shifted = backproject(f.depth_m[r0:r1, c0:c1], f.K, (f.instance_id == oid)[r0:r1, c0:c1])
        assert (r0, c0) == (0, 0) or not np.array_equal(shifted, crop)  # the origin is what makes them equal
        checked += 1
    assert checked >= 3


def test_kitti_axes_forward_motion_is_world_x(tmp_path):
    """A 1 m forward step (+z in KITTI camera axes) is +x in the world; +y down is -z (up is +z)."""
    p = tmp_path / "poses.txt"
    poses = np.stack([np.eye(4)] * 3)
    poses[1, 2, 3] = 1.0  # forward
    poses[2, 1, 3] = -1.0  # up in KITTI (y down)
    fmt.write_kitti_poses(p, poses)
    world, _ = fmt.read_trajectory_any(p)
    d = world[:, :3, 3] - world[0, :3, 3]
    np.testing.assert_allclose(d[1], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(d[2], [0, 0, 1], atol=1e-9)
    # the camera's optical axis (z) looks along world +x
    np.testing.assert_allclose(world[0, :3, 2], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(WORLD_FROM_KITTI[:3, :3] @ [0, 1, 0], [0, 0, -1], atol=1e-12)


def test_same_seed_same_bytes_different_seed_differs(tmp_path):
    cfg = SceneConfig(objects=15, frames=3)
    write_scene(make_scene("replica", 5, cfg), tmp_path / "a")
    write_scene(make_scene("replica", 5, cfg), tmp_path / "b")
    write_scene(make_scene("replica", 6, cfg), tmp_path / "c")
    assert _tree_hash(tmp_path / "a") == _tree_hash(tmp_path / "b")
    assert _tree_hash(tmp_path / "a") != _tree_hash(tmp_path / "c")
    sa = json.loads((tmp_path / "a" / "scene.json").read_text())
    sc = json.loads((tmp_path / "c" / "scene.json").read_text())
    assert sa["objects"] != sc["objects"]


def test_malformed_traj_row_names_file_and_line(small_replica, tmp_path):
    import shutil

    _, root = small_replica
    d = tmp_path / "bad"
    shutil.copytree(root / "map", d)
    lines = (d / "traj.txt").read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:15])
    (d / "traj.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"traj.txt:3: expected 16 numbers, got 15"):
        load_dataset(d)


def test_non_rigid_matrix_rejected(tmp_path):
    p = tmp_path / "traj.txt"
    m = np.eye(4); m[0, 0] = 1.5
    p.write_text(" ".join(map(str, np.eye(4).reshape(-1))) + "\n" + " ".join(map(str, m.reshape(-1))) + "\n")
    with pytest.raises(DatasetError, match=r"traj.txt:2: not a rigid transform"):
        fmt.read_replica_traj(p)


def test_missing_depth_file(small_replica, tmp_path):
    import shutil

    _, root = small_replica
    d = tmp_path / "nodepth"
    shutil.copytree(root / "map", d)
    (d / "results" / "depth000004.png").unlink()
    with pytest.raises(DatasetError, match=r"depth000004.png: depth file not found"):
        load_dataset(d)


def test_unknown_kind_and_no_half_written_output(tmp_path, capsys):
    from ssrloc.cli import main

    with pytest.raises(SystemExit) as e:
        main(["scene", "--kind", "moon", "--seed", "0", "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--kind" in err and len(err.strip().splitlines()) == 1
    existing = tmp_path / "existing"
    existing.mkdir(); (existing / "keep.txt").write_text("mine")
    assert main(["scene", "--kind", "replica", "--seed", "0", "--out", str(existing)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (existing / "keep.txt").read_text() == "mine" and len(list(existing.iterdir())) == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left beside it


def test_scene_around_given_path(tmp_path):
    """--path: a window of the real KITTI 00 poses builds a street scene around them."""
    from ssrloc.scenes.generate import DEFAULT_KITTI_POSES

    poses = fmt.read_kitti_poses(DEFAULT_KITTI_POSES)[:40:4]
    p = tmp_path / "00.txt"
    fmt.write_kitti_poses(p, poses)
    scene = make_scene("kitti", 0, path=p)
    np.testing.assert_allclose(scene.traversals[0].world_from_cam, WORLD_FROM_KITTI @ poses, atol=1e-8)
    assert len(scene.objects) > 3
    assert not np.allclose(scene.traversals[1].world_from_cam[:, :3, 3].mean(0), scene.traversals[0].world_from_cam[:, :3, 3].mean(0))


def test_apartment_twins_are_mirrored_or_rotated_copies():
    """The apartment's second room copies the first: mirrored about their wall (the default; a reflection, so the
    layouts differ) or rotated by 180 degrees (`twin="rotate"`: congruent, geometry alone cannot tell them apart);
    an unknown twin is a named error."""
    from scipy.spatial import cKDTree

    from ssrloc import UsageError

    for twin, flip in (("mirror", np.array([-1.0, 1.0])), ("rotate", np.array([-1.0, -1.0]))):
        sc = make_scene("apartment", 3, SceneConfig(objects=60, frames=20, twin=twin))
        (c0, s0), (c1, _) = [(np.array(r["centre"]), np.array(r["size"])) for r in sc.extra["rooms"][:2]]
        inside = lambda c: np.array([o.position[:2] for o in sc.objects  # noqa: E731
                                     if np.all(np.abs(np.asarray(o.position[:2]) - c) <= s0 / 2 + 1e-6)]) - c
        a, b = inside(c0), inside(c1)
        assert len(a) == len(b) >= 10 and sc.extra["twin"] == twin
        assert cKDTree(b).query(a * flip)[0].max() < 1e-5  # the copy, point for point
        assert cKDTree(b).query(a * flip * [1.0, -1.0])[0].max() > 0.1  # and not the other copy
    with pytest.raises(UsageError, match="twin"):
        make_scene("apartment", 3, SceneConfig(objects=60, frames=20, twin="shift"))


@pytest.mark.parametrize("layout", ["corridor", "row"])
def test_a_building_repeats_one_room_that_a_few_objects_tell_apart(layout):
    """`building`: k rooms of one type and size in a row, each the template's furniture translated (every object a
    look-alike of its counterparts: same class, colour, shape), and each made its own by its variants: one object
    recoloured (a look no other room has) and one added; too many rooms is a named error."""
    from scipy.spatial import cKDTree

    from ssrloc import UsageError

    sc = make_scene("building", 2, SceneConfig(objects=100, rooms=4, frames=20, layout=layout))
    rooms = [(np.array(r["centre"]), np.array(r["size"])) for r in sc.extra["rooms"]]
    assert len(rooms) == 4 and len({r["type"] for r in sc.extra["rooms"]}) == 1 and sc.extra["copies_of_room"] == 1
    per = []
    for c, s in rooms:
        objs = [o for o in sc.objects if np.all(np.abs(np.asarray(o.position[:2]) - c) <= s / 2 + 1e-6)]
        per.append(({(o.cls, o.colour) for o in objs}, np.array([o.position for o in objs]) - [*c, 0.0], objs))
    _, t_xy, t_objs = per[1]
    for k, (_, xy, objs) in enumerate(per):
        assert abs(len(xy) - len(t_xy)) <= 1 and len(xy) >= 20
        ref_xy, ref_objs = (per[0][1], per[0][2]) if k == 1 else (t_xy, t_objs)
        d, j = cKDTree(ref_xy).query(xy)
        assert (d < 1e-3).sum() >= len(ref_xy) - 1  # the template, translated (all but the added object)
        recoloured = [o for o, dd, jj in zip(objs, d, j) if dd < 1e-3 and o.colour != ref_objs[jj].colour]
        # its own recoloured object (a look of its own), and the reference room's
        assert 1 <= len(recoloured) <= 2 and any(o.group == 0 for o in recoloured), recoloured
        if k != 1:  # each copy in its original's look-alike group (all but the recoloured ones)
            same = [o.group == ref_objs[jj].group != 0 for o, dd, jj in zip(objs, d, j) if dd < 1e-3]
            assert sum(same) >= len(same) - 2, (k, sum(same), len(same))
    with pytest.raises(UsageError, match="rooms"):
        make_scene("building", 2, SceneConfig(objects=100, rooms=17, frames=20))
    # more variants: more objects of a copy that are not the template's (added ones, and one recoloured)
    more = make_scene("building", 2, SceneConfig(objects=100, rooms=4, frames=20, variants=5, layout=layout))
    assert len(more.objects) >= len(sc.objects) + 2 * 3 and more.extra["variants"] == 5


def test_a_corridor_building_is_walked_through_its_doors_and_queried_from_inside_a_room():
    """The corridor layout: every room's one doorway at the same place of its -y wall, onto a corridor that repeats
    with the rooms; the map walk enters and leaves each room through its doorway (it crosses the rooms' wall nowhere
    else) and visits every room; the query starts inside the room the scene drew, and over seeds that room varies."""
    sc = make_scene("building", 3, SceneConfig(objects=120, rooms=4))
    rooms = [(np.array(r["centre"]), np.array(r["size"])) for r in sc.extra["rooms"]]
    hall_c, hall_s = (np.array(sc.extra["corridor"][k]) for k in ("centre", "size"))
    wall_y = hall_c[1] + hall_s[1] / 2
    assert all(abs((c[1] - s[1] / 2) - wall_y) < 1e-9 for c, s in rooms)  # the rooms open onto the corridor
    # the corridor repeats too: the stretch in front of each room holds the template stretch's fillers, translated
    stretch = [np.array([o.position[:2] for o in sc.objects if abs(o.position[1] - hall_c[1]) < hall_s[1] / 2
                         and abs(o.position[0] - c[0]) < s[0] / 2]) - [c[0], hall_c[1]] for c, s in rooms]
    assert all(len(x) == len(stretch[0]) >= 2 for x in stretch), [len(x) for x in stretch]
    assert all(np.abs(np.sort(x, axis=0) - np.sort(stretch[0], axis=0)).max() < 1e-3 for x in stretch)
    for t in sc.traversals:
        xy = t.world_from_cam[:, :2, 3]
        cross = np.flatnonzero(np.sign(xy[:-1, 1] - wall_y) != np.sign(xy[1:, 1] - wall_y))
        assert len(cross) >= 2
        at = xy[cross, 0] + (xy[cross + 1, 0] - xy[cross, 0]) * (wall_y - xy[cross, 1]) / (xy[cross + 1, 1] - xy[cross, 1])
        off = at[:, None] - np.array([c[0] for c, _ in rooms])[None]
        # every crossing at one offset from its room's centre (one doorway per room, at the same place of each)
        nearest = off[np.arange(len(at)), np.abs(off).argmin(axis=1)]
        assert np.ptp(nearest) < 0.55 * 2, (t.name, nearest)
    visited = {int(np.argmin([np.abs(p[0] - c[0]) for c, _ in rooms])) for p in sc.traversals[0].world_from_cam[:, :2, 3]
               if p[1] > wall_y + 1.0}
    assert visited == set(range(4))
    first = sc.traversals[1].world_from_cam[0, :2, 3]
    c, s = rooms[sc.extra["query_starts_in_room"]]
    assert np.all(np.abs(first - c) < s / 2)
    starts = {make_scene("building", seed, SceneConfig(objects=40, rooms=4, frames=8)).extra["query_starts_in_room"]
              for seed in range(6)}
    assert len(starts) >= 2


def test_a_layout_is_a_buildings_only(tmp_path):
    from ssrloc import UsageError
    from ssrloc.experiments.make_scene import make_dataset

    with pytest.raises(UsageError, match="^layout: .*replica scene has none"):
        make_dataset(kind="replica", seed=0, out=tmp_path / "r", layout="row")
    with pytest.raises(UsageError, match="^layout: unknown layout 'ring'"):
        make_scene("building", 0, SceneConfig(objects=40, rooms=2, frames=8, layout="ring"))
    assert not (tmp_path / "r").exists()


def test_variants_are_a_buildings_only(tmp_path):
    from ssrloc import UsageError
    from ssrloc.experiments.make_scene import make_dataset

    with pytest.raises(UsageError, match="^variants: .*replica scene has none"):
        make_dataset(kind="replica", seed=0, out=tmp_path / "r", variants=3)
    with pytest.raises(UsageError, match="^variants: must be in 0..20"):
        make_dataset(kind="building", seed=0, out=tmp_path / "b", variants=21)
    assert not (tmp_path / "r").exists() and not (tmp_path / "b").exists()
