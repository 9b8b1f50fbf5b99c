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
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image

from ssrloc.errors import DatasetError, UsageError
from ssrloc.types import Frame, Sequence

from . import formats as fmt
from .generate import REPLICA_FULL, Scene, intrinsics
from .odometry import noisy_odometry
from .render import Renderer

ODOMETRY_SEED_OFFSET = 7919  # odometry noise stream is derived from the scene seed


@dataclass
class Dataset:
    root: Path
    traversals: dict[str, Sequence]
    scene_json: dict | None

    def traversal(self, name: str | None, role: str) -> Sequence:
        """The traversal `name`, or by role: 'map' -> the first, 'query' -> the second (or the first)."""
        names = list(self.traversals)
        if name is not None:
            if name not in self.traversals:
                raise UsageError(f"--traversal: {self.root} has no traversal {name!r} (has {', '.join(names)})")
            return self.traversals[name]
        if role == "query" and len(names) > 1:
            return self.traversals[names[1]]
        return self.traversals[names[0]]


# ------------------------------------------------------------------ writing
def _png_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", optimize=False, compress_level=6)
    return buf.getvalue()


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
        "format": "ssrloc-scene/1",
        "kind": scene.kind, "seed": scene.seed, "layout": scene.layout,
        "width": scene.width, "height": scene.height, "K": np.round(scene.K, 9).tolist(),
        "max_depth_m": scene.max_depth_m,
        "traversals": [t.name for t in scene.traversals],
        "objects": [o.to_json() for o in scene.objects],
        **scene.extra,
    }


@dataclass
class _TmpOut:
    """Write into a sibling temp folder, then move into place: an existing folder is never half-overwritten."""

    out: Path
    overwrite: bool

    def __enter__(self) -> Path:
        if self.out.exists() and any(self.out.iterdir()) and not self.overwrite:
            raise UsageError(f"--out: {self.out} exists and is not empty (pass --overwrite to replace it)")
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", dir=self.out.parent))
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        if self.out.exists():
            old = self.out.with_name(f".{self.out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(self.out, old)
            os.replace(self.tmp, self.out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.out)
        os.chmod(self.out, 0o755)
        return False


def write_scene(scene: Scene, out: Path, overwrite: bool = False,
                progress: Callable[[int, int], None] | None = None) -> Path:
    """Render every traversal of `scene` and write the dataset folder `out` (atomically)."""
    out = Path(out)
    total = sum(len(t.world_from_cam) for t in scene.traversals)
    done = 0
    renderer = Renderer(scene)
    rng = np.random.default_rng(scene.seed + ODOMETRY_SEED_OFFSET)
    with _TmpOut(out, overwrite) as tmp:
        (tmp / "scene.json").write_text(json.dumps(scene_json(scene), indent=1, sort_keys=True) + "\n")
        for ti, trav in enumerate(scene.traversals):
            odom = noisy_odometry(trav.world_from_cam, rng)
            if scene.kind == "replica":
                d = tmp / trav.name
                (d / "results").mkdir(parents=True)
                (d / "instances").mkdir()
                fmt.write_replica_traj(d / "traj.txt", trav.world_from_cam)
                fmt.write_cam_params(d / "cam_params.json", scene.width, scene.height, scene.K, fmt.REPLICA_DEPTH_SCALE)
                depth_scale = fmt.REPLICA_DEPTH_SCALE
                names = ("results/frame{:06d}.jpg", "results/depth{:06d}.png", "instances/instance{:06d}.png")
            else:
                seq = f"{ti:02d}"
                d = tmp / "sequences" / seq
                for sub in ("image_2", "depth_2", "instance_2"):
                    (d / sub).mkdir(parents=True)
                (tmp / "poses").mkdir(exist_ok=True)
                fmt.write_kitti_calib(d / "calib.txt", scene.K)
                _, cam0_from_cam2 = fmt.read_kitti_calib(d / "calib.txt")
                fmt.write_kitti_poses(tmp / "poses" / f"{seq}.txt", fmt.kitti_cam0_from_world(trav.world_from_cam, cam0_from_cam2))
                depth_scale = fmt.KITTI_DEPTH_SCALE
                names = ("image_2/{:06d}.png", "depth_2/{:06d}.png", "instance_2/{:06d}.png")
            (d / "times.txt").write_text("".join(f"{t:.6e}\n" for t in trav.timestamps_s))
            fmt.write_odometry(d / "odometry.txt", odom)
            for i, pose in enumerate(trav.world_from_cam):
                r = renderer.render(pose, scene.K, scene.width, scene.height)
                rgb_bytes = _jpg_bytes(r.rgb) if names[0].endswith(".jpg") else _png_bytes(r.rgb)
                (d / names[0].format(i)).write_bytes(rgb_bytes)
                (d / names[1].format(i)).write_bytes(_png_bytes(_depth_u16(r.depth_m, depth_scale)))
                (d / names[2].format(i)).write_bytes(_png_bytes(_instance_u16(r.instance_id)))
                done += 1
                if progress:
                    progress(done, total)
        from .topdown import plot_topdown

        plot_topdown(scene, tmp / "topdown.png")
    return out


# ------------------------------------------------------------------ reading
def _read_png(path: Path) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        with Image.open(path) as im:
            return np.asarray(im)
    except OSError as e:
        raise DatasetError(f"{path}: unreadable image ({e})") from None


def _check_files(paths: list[Path], what: str) -> None:
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise DatasetError(f"{missing[0]}: {what} file not found ({len(missing)} of {len(paths)} missing)")


def _odometry_for(d: Path, poses: np.ndarray, seed: int = 0) -> tuple[np.ndarray, str]:
    if (d / "odometry.txt").is_file():
        return fmt.read_odometry(d / "odometry.txt", len(poses)), "odometry.txt"
    return noisy_odometry(poses, np.random.default_rng(seed)), "odometry synthesized from ground truth (seed 0)"


def _times_for(path: Path, n: int, default_dt: float = 0.1) -> np.ndarray:
    if not path.is_file():
        return np.arange(n) * default_dt
    times = np.array([r[1][0] for r in fmt._rows(path, (1,))])
    if len(times) != n:
        raise DatasetError(f"{path}: {len(times)} timestamps for {n} poses")
    return times


def load_replica_sequence(d: Path, name: str | None = None) -> Sequence:
    """A Replica (NICE-SLAM / ConceptGraphs) scene folder: results/, traj.txt, cam_params.json here or above."""
    d = Path(d)
    poses = fmt.read_replica_traj(d / "traj.txt")
    n = len(poses)
    cam = next((p / "cam_params.json" for p in (d, d.parent) if (p / "cam_params.json").is_file()), None)
    if cam is not None:
        width, height, K, scale = fmt.read_cam_params(cam)
    else:
        width, height, K = intrinsics(REPLICA_FULL, 1.0)
        scale = fmt.REPLICA_DEPTH_SCALE
    rgb_paths = [d / "results" / f"frame{i:06d}.jpg" for i in range(n)]
    depth_paths = [d / "results" / f"depth{i:06d}.png" for i in range(n)]
    inst_paths = [d / "instances" / f"instance{i:06d}.png" for i in range(n)]
    _check_files(rgb_paths, "RGB")
    _check_files(depth_paths, "depth")
    has_inst = (d / "instances").is_dir()
    if has_inst:
        _check_files(inst_paths, "instance")
    odom, odom_src = _odometry_for(d, poses)
    times = _times_for(d / "times.txt", n, 1.0 / 30)

    def load(i: int) -> Frame:
        depth = _read_png(depth_paths[i])
        if depth.shape != (height, width):
            raise DatasetError(f"{depth_paths[i]}: depth is {depth.shape}, camera says {(height, width)}")
        return Frame(i, float(times[i]), _read_png(rgb_paths[i]), (depth.astype(np.float32) / np.float32(scale)),
                     K, poses[i], _read_png(inst_paths[i]).astype(np.int32) if has_inst else None, odom[i])

    return Sequence(name or d.name, times, poses, K, width, height, odom, load, f"replica:{d} ({odom_src})")


def load_kitti_sequence(root: Path, seq: str, name: str | None = None) -> Sequence:
    """A KITTI odometry sequence: root/sequences/XX/{image_2,calib.txt,times.txt}, root/poses/XX.txt."""
    root = Path(root)
    d = root / "sequences" / seq
    K, cam0_from_cam2 = fmt.read_kitti_calib(d / "calib.txt")
    poses = fmt.kitti_world_from_cam2(fmt.read_kitti_poses(root / "poses" / f"{seq}.txt"), cam0_from_cam2)
    n = len(poses)
    times = _times_for(d / "times.txt", n)
    rgb_paths = [d / "image_2" / f"{i:06d}.png" for i in range(n)]
    _check_files(rgb_paths, "image_2")
    has_depth, has_inst = (d / "depth_2").is_dir(), (d / "instance_2").is_dir()
    depth_paths = [d / "depth_2" / f"{i:06d}.png" for i in range(n)]
    inst_paths = [d / "instance_2" / f"{i:06d}.png" for i in range(n)]
    if has_depth:
        _check_files(depth_paths, "depth_2")
    if has_inst:
        _check_files(inst_paths, "instance_2")
    first = _read_png(rgb_paths[0])
    height, width = first.shape[:2]
    odom, odom_src = _odometry_for(d, poses)

    def load(i: int) -> Frame:
        rgb = _read_png(rgb_paths[i])
        depth = (_read_png(depth_paths[i]).astype(np.float32) / np.float32(fmt.KITTI_DEPTH_SCALE)) if has_depth \
            else np.zeros((height, width), np.float32)
        inst = _read_png(inst_paths[i]).astype(np.int32) if has_inst else None
        return Frame(i, float(times[i]), rgb, depth, K, poses[i], inst, odom[i])

    return Sequence(name or seq, times, poses, K, width, height, odom, load, f"kitti:{d} ({odom_src})")


def load_dataset(path: Path) -> Dataset:
    """Load a dataset folder written by `ssrloc scene`, a Replica scene folder or a KITTI odometry root."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    meta = None
    if (root / "scene.json").is_file():
        try:
            meta = json.loads((root / "scene.json").read_text())
        except ValueError as e:
            raise DatasetError(f"{root / 'scene.json'}: not JSON ({e})") from None
    trav: dict[str, Sequence] = {}
    if (root / "sequences").is_dir():
        seqs = sorted(p.name for p in (root / "sequences").iterdir() if p.is_dir())
        names = meta["traversals"] if meta else seqs
        for seq, name in zip(seqs, names):
            trav[name] = load_kitti_sequence(root, seq, name)
    elif (root / "traj.txt").is_file():
        trav[root.name] = load_replica_sequence(root)
    else:
        names = meta["traversals"] if meta else sorted(p.name for p in root.iterdir() if (p / "traj.txt").is_file())
        for name in names:
            trav[name] = load_replica_sequence(root / name, name)
    if not trav:
        raise DatasetError(f"{root}: no Replica traj.txt or KITTI sequences/ found")
    return Dataset(root, trav, meta)
