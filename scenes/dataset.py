"""Write a generated Scene in the standard layouts and load any supported dataset folder as Sequences.

Generated `replica` scene:                      Generated `kitti` scene:
    DIR/scene.json                                  DIR/scene.json
    DIR/<traversal>/results/frame%06d.jpg           DIR/sequences/XX/image_2/%06d.png
    DIR/<traversal>/results/depth%06d.png           DIR/sequences/XX/depth_2/%06d.png     (ours, uint16 / 256)
    DIR/<traversal>/instances/instance%06d.png      DIR/sequences/XX/instance_2/%06d.png  (ours)
    DIR/<traversal>/traj.txt, cam_params.json       DIR/sequences/XX/calib.txt, times.txt
    DIR/<traversal>/odometry.txt, times.txt (ours)  DIR/sequences/XX/odometry.txt          (ours)
    DIR/topdown.png                                 DIR/poses/XX.txt, DIR/topdown.png

A downloaded Replica scene (`room0/results`, `room0/traj.txt`, `cam_params.json` beside or above it) or a
KITTI odometry root (`sequences/XX`, `poses/XX.txt`) loads with the same readers.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image

from ssrloc.core import formats as fmt
from ssrloc.core.camera import KITTI_DEPTH_SCALE, REPLICA_DEPTH_SCALE, REPLICA_FULL, intrinsics
from ssrloc.core.errors import DatasetError, UsageError
from ssrloc.core.images import png_bytes, read_image
from ssrloc.core.io import atomic_output
from ssrloc.core.sensing import OdometryNoise, Sensing
from ssrloc.core.truth import FORMAT, SceneTruth
from ssrloc.core.types import Frame, SceneKind, Sequence

from .generate import Scene
from .layouts import KittiLayout, ReplicaLayout
from .odometry import measured_gravity, noisy_depth, noisy_odometry
from .render import Renderer
from .topdown import plot_topdown

# Each noise stream is derived from (scene seed, traversal, [frame], salt): the same bytes whatever order
# (or process) the frames are rendered in.
ODOMETRY_SALT, GRAVITY_SALT, DEPTH_SALT = 7919, 7927, 7933


@dataclass
class Dataset:
    """A loaded dataset: its traversals by name, its kind (read once, here) and, for generated scenes, the
    ground truth of `scene.json`, parsed once."""

    root: Path
    traversals: dict[str, Sequence]
    truth: SceneTruth | None
    kind: SceneKind

    def traversal(self, name: str | None, role: str) -> Sequence:
        """The traversal `name`, or by role: 'map' -> the first, 'query' -> the second (or the first)."""
        names = list(self.traversals)
        if name is not None:
            if name not in self.traversals:
                raise UsageError(f"{self.root} has no traversal {name!r} (has {', '.join(names)})", param="traversal")
            return self.traversals[name]
        if role == "query" and len(names) > 1:
            return self.traversals[names[1]]
        return self.traversals[names[0]]


# ------------------------------------------------------------------ writing
def _jpg_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="JPEG", quality=95, subsampling=0)
    return buf.getvalue()


def _depth_u16(depth_m: np.ndarray, scale: float) -> np.ndarray:
    return np.clip(np.round(depth_m.astype(np.float64) * scale), 0, 65535).astype(np.uint16)


def _instance_u16(instance_id: np.ndarray) -> np.ndarray:
    if instance_id.max(initial=0) > 65535:
        raise UsageError("more than 65535 instances do not fit a 16-bit instance PNG")
    return instance_id.astype(np.uint16)


def scene_json(scene: Scene) -> dict:
    return {
        "format": FORMAT,
        "kind": scene.kind.value, "seed": scene.seed, "layout": scene.layout,
        "width": scene.width, "height": scene.height, "K": np.round(scene.K, 9).tolist(),
        "max_depth_m": scene.max_depth_m,
        "traversals": [t.name for t in scene.traversals],
        "length_m": {t.name: round(t.length_m, 3) for t in scene.traversals},
        "sensing": scene.sensing.to_json(),
        "objects": [o.to_json() for o in scene.objects],
        **scene.extra,
    }


def write_scene(scene: Scene, out: Path, overwrite: bool = False,
                progress: Callable[[int, int], None] | None = None) -> Path:
    """Render every traversal of `scene` and write the dataset folder `out` (atomically)."""
    out = Path(out)
    total = sum(len(t.world_from_cam) for t in scene.traversals)
    done = 0
    renderer = Renderer(scene)
    sensing = scene.sensing
    meta = scene_json(scene)
    with atomic_output(out, what="out", overwrite=overwrite, folder=True) as tmp:
        for ti, trav in enumerate(scene.traversals):
            odom = noisy_odometry(trav.world_from_cam, np.random.default_rng([scene.seed, ti, ODOMETRY_SALT]),
                                  sensing.odometry)
            gravity = measured_gravity(trav.world_from_cam, np.random.default_rng([scene.seed, ti, GRAVITY_SALT]),
                                       sensing.gravity)
            if scene.kind is not SceneKind.KITTI:
                lay = ReplicaLayout(tmp / trav.name)
                _mkdirs(lay)
                fmt.write_replica_traj(lay.traj, trav.world_from_cam)
                fmt.write_cam_params(lay.cam_params, scene.width, scene.height, scene.K, REPLICA_DEPTH_SCALE)
                depth_scale = REPLICA_DEPTH_SCALE
            else:
                lay = KittiLayout(tmp, f"{ti:02d}")
                _mkdirs(lay)
                lay.poses.parent.mkdir(exist_ok=True)
                fmt.write_kitti_calib(lay.calib, scene.K)
                _, cam0_from_cam2 = fmt.read_kitti_calib(lay.calib)
                world_from_kitti0, rel = fmt.kitti_relative_poses(trav.world_from_cam, cam0_from_cam2)
                fmt.write_kitti_poses(lay.poses, rel)
                meta.setdefault("kitti_world_from_first_cam0", {})[lay.seq] = np.round(world_from_kitti0, 12).tolist()
                depth_scale = KITTI_DEPTH_SCALE
            fmt.write_times(lay.times, trav.timestamps_s)
            fmt.write_odometry(lay.odometry, odom)
            fmt.write_gravity(lay.gravity, gravity)
            for i, pose in enumerate(trav.world_from_cam):
                r = renderer.render(pose, scene.K, scene.width, scene.height)
                depth = noisy_depth(r.depth_m, np.random.default_rng([scene.seed, ti, i, DEPTH_SALT]), sensing.depth,
                                    float(scene.K[0, 0]))
                rgb_path = lay.rgb(i)
                rgb_path.write_bytes(_jpg_bytes(r.rgb) if rgb_path.suffix == ".jpg" else png_bytes(r.rgb))
                lay.depth(i).write_bytes(png_bytes(_depth_u16(depth, depth_scale)))
                lay.instance(i).write_bytes(png_bytes(_instance_u16(r.instance_id)))
                done += 1
                if progress:
                    progress(done, total)
        (tmp / "scene.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
        plot_topdown(scene, tmp / "topdown.png")
    return out


def _mkdirs(layout) -> None:
    for d in layout.image_dirs:
        d.mkdir(parents=True, exist_ok=True)


# ------------------------------------------------------------------ reading
def _read_image(path: Path, shape: tuple[int, int] | None, what: str, sixteen_bit: bool = False) -> np.ndarray:
    """Decode one frame image; its size is checked against `shape` (H, W) before the pixels are decoded."""
    return read_image(path, what, shape, sixteen_bit)


def _check_files(paths: list[Path], what: str) -> None:
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise DatasetError(f"{missing[0]}: {what} file not found ({len(missing)} of {len(paths)} missing)")


def _odometry_for(path: Path, poses: np.ndarray) -> tuple[np.ndarray, str]:
    if path.is_file():
        return fmt.read_odometry(path, len(poses)), "odometry.txt"
    return noisy_odometry(poses, np.random.default_rng(0)), "odometry synthesized from ground truth (seed 0, default drift)"


def _gravity_for(path: Path, n: int) -> np.ndarray | None:
    return fmt.read_gravity(path, n) if path.is_file() else None


def load_replica_sequence(d: Path, name: str | None = None, kind: SceneKind = SceneKind.REPLICA) -> Sequence:
    """A Replica (NICE-SLAM / ConceptGraphs) scene folder: results/, traj.txt, cam_params.json here or above."""
    lay = ReplicaLayout(Path(d))
    d = lay.dir
    poses = fmt.read_replica_traj(lay.traj)
    n = len(poses)
    cam = next((p / lay.cam_params.name for p in (d, d.parent) if (p / lay.cam_params.name).is_file()), None)
    if cam is not None:
        width, height, K, scale = fmt.read_cam_params(cam)
    else:
        width, height, K = intrinsics(REPLICA_FULL, 1.0)
        scale = REPLICA_DEPTH_SCALE
    rgb_paths = [lay.rgb(i) for i in range(n)]
    depth_paths = [lay.depth(i) for i in range(n)]
    inst_paths = [lay.instance(i) for i in range(n)]
    _check_files(rgb_paths, "RGB")
    _check_files(depth_paths, "depth")
    has_inst = lay.instance_dir.is_dir()
    if has_inst:
        _check_files(inst_paths, "instance")
    odom, odom_src = _odometry_for(lay.odometry, poses)
    gravity = _gravity_for(lay.gravity, n)
    times = fmt.read_times(lay.times, n, 1.0 / 30)
    shape = (height, width)

    def load(i: int) -> Frame:
        depth = _read_image(depth_paths[i], shape, "depth", sixteen_bit=True)
        inst = _read_image(inst_paths[i], shape, "instance").astype(np.int32) if has_inst else None
        return Frame(i, float(times[i]), _read_image(rgb_paths[i], shape, "RGB"),
                     depth.astype(np.float32) / np.float32(scale), K, poses[i], inst, odom[i],
                     None if gravity is None else gravity[i])

    return Sequence(name or d.name, times, poses, K, width, height, odom, load, f"replica:{d} ({odom_src})", kind, gravity,
                    rgb_paths.__getitem__)


def load_kitti_sequence(root: Path, seq: str, name: str | None = None,
                        world_from_kitti0: np.ndarray | None = None) -> Sequence:
    """A KITTI odometry sequence: root/sequences/XX/{image_2,calib.txt,times.txt}, root/poses/XX.txt."""
    lay = KittiLayout(Path(root), seq)
    K, cam0_from_cam2 = fmt.read_kitti_calib(lay.calib)
    rel = fmt.read_kitti_poses(lay.poses)
    poses = fmt.kitti_world_from_cam2(rel, cam0_from_cam2, *(() if world_from_kitti0 is None else (world_from_kitti0,)))
    n = len(poses)
    times = fmt.read_times(lay.times, n, 0.1)
    rgb_paths = [lay.rgb(i) for i in range(n)]
    _check_files(rgb_paths, "image_2")
    has_depth, has_inst = lay.depth_dir.is_dir(), lay.instance_dir.is_dir()
    depth_paths = [lay.depth(i) for i in range(n)]
    inst_paths = [lay.instance(i) for i in range(n)]
    if has_depth:
        _check_files(depth_paths, "depth_2")
    if has_inst:
        _check_files(inst_paths, "instance_2")
    height, width = _read_image(rgb_paths[0], None, "image_2").shape[:2]
    fmt.check_intrinsics(lay.calib, width, height, K)
    odom, odom_src = _odometry_for(lay.odometry, poses)
    gravity = _gravity_for(lay.gravity, n)
    shape = (height, width)

    def load(i: int) -> Frame:
        rgb = _read_image(rgb_paths[i], shape, "image_2")
        depth = (_read_image(depth_paths[i], shape, "depth_2", sixteen_bit=True).astype(np.float32)
                 / np.float32(KITTI_DEPTH_SCALE)) if has_depth else np.zeros(shape, np.float32)
        inst = _read_image(inst_paths[i], shape, "instance_2").astype(np.int32) if has_inst else None
        return Frame(i, float(times[i]), rgb, depth, K, poses[i], inst, odom[i], None if gravity is None else gravity[i])

    return Sequence(name or seq, times, poses, K, width, height, odom, load, f"kitti:{lay.dir} ({odom_src})",
                    SceneKind.KITTI, gravity, rgb_paths.__getitem__)


def load_dataset(path: Path) -> Dataset:
    """Load a dataset folder written by `ssrloc scene`, a Replica scene folder or a KITTI odometry root.
    The scene kind is decided here, once: scene.json's `kind`, else the layout (KITTI `sequences/` or Replica)."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    truth, meta = None, {}
    if (root / "scene.json").is_file():
        truth, meta = read_scene_truth(root / "scene.json")
    trav: dict[str, Sequence] = {}
    if (root / "sequences").is_dir():
        kind = SceneKind.KITTI
        seqs = sorted(p.name for p in (root / "sequences").iterdir() if p.is_dir())
        names = list(truth.traversals) if truth else seqs
        if truth and len(names) != len(seqs):
            raise DatasetError(f"{root / 'scene.json'}: lists {len(names)} traversals, {root / 'sequences'} has {len(seqs)}")
        frames = meta.get("kitti_world_from_first_cam0", {})
        if not isinstance(frames, dict):
            raise DatasetError(f"{root / 'scene.json'}: 'kitti_world_from_first_cam0' is not an object")
        for seq, name in zip(seqs, names):
            w0 = _pose_4x4(frames[seq], root / "scene.json") if seq in frames else None
            trav[name] = load_kitti_sequence(root, seq, name, w0)
    else:
        kind = truth.kind if truth else SceneKind.REPLICA
        if kind is SceneKind.KITTI:
            raise DatasetError(f"{root}: scene.json says kitti but there is no sequences/ folder")
        if ReplicaLayout(root).traj.is_file():
            trav[root.name] = load_replica_sequence(root, kind=kind)
        else:
            names = list(truth.traversals) if truth else sorted(p.name for p in root.iterdir() if ReplicaLayout(p).traj.is_file())
            for name in names:
                trav[name] = load_replica_sequence(root / name, name, kind)
    if not trav:
        raise DatasetError(f"{root}: no Replica traj.txt or KITTI sequences/ found")
    # the odometry's stated accuracy: scene.json's, or the default drift a synthesized odometry was made with; a
    # user's own odometry.txt states none
    stated = Sensing.from_json(meta["sensing"], str(root / "scene.json")).odometry if "sensing" in meta else None
    for seq in trav.values():
        if "odometry synthesized" in seq.source:
            seq.odometry_noise = OdometryNoise()
        elif stated is not None:
            seq.odometry_noise = stated if stated.enabled else None  # ideal odometry: the filter keeps its constants
    if truth and truth.kind is not kind:
        raise DatasetError(f"{root / 'scene.json'}: kind {truth.kind.value!r} does not match the {kind.value} layout")
    return Dataset(root, trav, truth, kind)


def _pose_4x4(value, where: Path) -> np.ndarray:
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise DatasetError(f"{where}: a kitti_world_from_first_cam0 entry is not a finite 4x4 matrix")
    return a


def read_scene_truth(path: Path) -> tuple[SceneTruth, dict]:
    """scene.json -> (its typed, checked ground truth, the raw object for layout extras)."""
    path = Path(path)
    try:
        meta = json.loads(fmt.read_text(path))
    except (ValueError, RecursionError) as e:
        raise DatasetError(f"{path}: not JSON ({type(e).__name__}: {str(e)[:80]})") from None
    return SceneTruth.parse(meta, str(path)), meta
