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
from ssrloc.core.io import atomic_output
from ssrloc.core.types import Frame, SceneKind, Sequence

from .generate import Scene
from .odometry import measured_gravity, noisy_depth, noisy_odometry
from .render import Renderer
from .topdown import plot_topdown

# Each noise stream is derived from (scene seed, traversal, [frame], salt): the same bytes whatever order
# (or process) the frames are rendered in.
ODOMETRY_SALT, GRAVITY_SALT, DEPTH_SALT = 7919, 7927, 7933


@dataclass
class Dataset:
    """A loaded dataset: its traversals by name, its kind (read once, here) and, for generated scenes, the
    ground truth of `scene.json`."""

    root: Path
    traversals: dict[str, Sequence]
    scene_json: dict | None
    kind: SceneKind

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
    kitti_frames: dict[str, list] = {}
    with atomic_output(out, what="--out", overwrite=overwrite, folder=True) as tmp:
        (tmp / "scene.json").write_text(json.dumps(scene_json(scene), indent=1, sort_keys=True) + "\n")
        for ti, trav in enumerate(scene.traversals):
            odom = noisy_odometry(trav.world_from_cam, np.random.default_rng([scene.seed, ti, ODOMETRY_SALT]),
                                  sensing.odometry)
            gravity = measured_gravity(trav.world_from_cam, np.random.default_rng([scene.seed, ti, GRAVITY_SALT]),
                                       sensing.gravity)
            if scene.kind is not SceneKind.KITTI:
                d = tmp / trav.name
                (d / "results").mkdir(parents=True)
                (d / "instances").mkdir()
                fmt.write_replica_traj(d / "traj.txt", trav.world_from_cam)
                fmt.write_cam_params(d / "cam_params.json", scene.width, scene.height, scene.K, REPLICA_DEPTH_SCALE)
                depth_scale = REPLICA_DEPTH_SCALE
                names = ("results/frame{:06d}.jpg", "results/depth{:06d}.png", "instances/instance{:06d}.png")
            else:
                seq = f"{ti:02d}"
                d = tmp / "sequences" / seq
                for sub in ("image_2", "depth_2", "instance_2"):
                    (d / sub).mkdir(parents=True)
                (tmp / "poses").mkdir(exist_ok=True)
                fmt.write_kitti_calib(d / "calib.txt", scene.K)
                _, cam0_from_cam2 = fmt.read_kitti_calib(d / "calib.txt")
                world_from_kitti0, rel = fmt.kitti_relative_poses(trav.world_from_cam, cam0_from_cam2)
                fmt.write_kitti_poses(tmp / "poses" / f"{seq}.txt", rel)
                kitti_frames[seq] = np.round(world_from_kitti0, 12).tolist()
                depth_scale = KITTI_DEPTH_SCALE
                names = ("image_2/{:06d}.png", "depth_2/{:06d}.png", "instance_2/{:06d}.png")
            fmt.write_times(d / "times.txt", trav.timestamps_s)
            fmt.write_odometry(d / "odometry.txt", odom)
            fmt.write_gravity(d / "gravity.txt", gravity)
            for i, pose in enumerate(trav.world_from_cam):
                r = renderer.render(pose, scene.K, scene.width, scene.height)
                depth = noisy_depth(r.depth_m, np.random.default_rng([scene.seed, ti, i, DEPTH_SALT]), sensing.depth,
                                    float(scene.K[0, 0]))
                rgb_bytes = _jpg_bytes(r.rgb) if names[0].endswith(".jpg") else _png_bytes(r.rgb)
                (d / names[0].format(i)).write_bytes(rgb_bytes)
                (d / names[1].format(i)).write_bytes(_png_bytes(_depth_u16(depth, depth_scale)))
                (d / names[2].format(i)).write_bytes(_png_bytes(_instance_u16(r.instance_id)))
                done += 1
                if progress:
                    progress(done, total)
        if kitti_frames:
            meta = json.loads((tmp / "scene.json").read_text())
            meta["kitti_world_from_first_cam0"] = kitti_frames
            (tmp / "scene.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
        plot_topdown(scene, tmp / "topdown.png")
    return out


# ------------------------------------------------------------------ reading
MAX_IMAGE_PIXELS = 50_000_000  # larger images are refused before decoding (decompression bombs)


def _read_image(path: Path, shape: tuple[int, int] | None, what: str, sixteen_bit: bool = False) -> np.ndarray:
    """Decode one image file; its size is checked against `shape` (H, W) before the pixels are decoded."""
    if not path.is_file():
        raise DatasetError(f"{path}: {what} file not found")
    try:
        with Image.open(path) as im:
            w, h = im.size
            if w * h > MAX_IMAGE_PIXELS:
                raise DatasetError(f"{path}: {w}x{h} pixels is more than the {MAX_IMAGE_PIXELS} an image may have")
            if shape is not None and (h, w) != tuple(shape):
                raise DatasetError(f"{path}: {what} image is {w}x{h}, the camera says {shape[1]}x{shape[0]}")
            if sixteen_bit and im.mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise DatasetError(f"{path}: {what} must be a 16-bit PNG, got mode {im.mode!r}")
            arr = np.asarray(im)
    except DatasetError:
        raise
    except (OSError, ValueError, Image.DecompressionBombError) as e:
        raise DatasetError(f"{path}: unreadable {what} image ({e})") from None
    return arr


def _check_files(paths: list[Path], what: str) -> None:
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise DatasetError(f"{missing[0]}: {what} file not found ({len(missing)} of {len(paths)} missing)")


def _odometry_for(d: Path, poses: np.ndarray) -> tuple[np.ndarray, str]:
    if (d / "odometry.txt").is_file():
        return fmt.read_odometry(d / "odometry.txt", len(poses)), "odometry.txt"
    return noisy_odometry(poses, np.random.default_rng(0)), "odometry synthesized from ground truth (seed 0, default drift)"


def _gravity_for(d: Path, n: int) -> np.ndarray | None:
    return fmt.read_gravity(d / "gravity.txt", n) if (d / "gravity.txt").is_file() else None


def load_replica_sequence(d: Path, name: str | None = None, kind: SceneKind = SceneKind.REPLICA) -> Sequence:
    """A Replica (NICE-SLAM / ConceptGraphs) scene folder: results/, traj.txt, cam_params.json here or above."""
    d = Path(d)
    poses = fmt.read_replica_traj(d / "traj.txt")
    n = len(poses)
    cam = next((p / "cam_params.json" for p in (d, d.parent) if (p / "cam_params.json").is_file()), None)
    if cam is not None:
        width, height, K, scale = fmt.read_cam_params(cam)
    else:
        width, height, K = intrinsics(REPLICA_FULL, 1.0)
        scale = REPLICA_DEPTH_SCALE
    rgb_paths = [d / "results" / f"frame{i:06d}.jpg" for i in range(n)]
    depth_paths = [d / "results" / f"depth{i:06d}.png" for i in range(n)]
    inst_paths = [d / "instances" / f"instance{i:06d}.png" for i in range(n)]
    _check_files(rgb_paths, "RGB")
    _check_files(depth_paths, "depth")
    has_inst = (d / "instances").is_dir()
    if has_inst:
        _check_files(inst_paths, "instance")
    odom, odom_src = _odometry_for(d, poses)
    gravity = _gravity_for(d, n)
    times = fmt.read_times(d / "times.txt", n, 1.0 / 30)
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
    root = Path(root)
    d = root / "sequences" / seq
    K, cam0_from_cam2 = fmt.read_kitti_calib(d / "calib.txt")
    rel = fmt.read_kitti_poses(root / "poses" / f"{seq}.txt")
    poses = fmt.kitti_world_from_cam2(rel, cam0_from_cam2, *(() if world_from_kitti0 is None else (world_from_kitti0,)))
    n = len(poses)
    times = fmt.read_times(d / "times.txt", n, 0.1)
    rgb_paths = [d / "image_2" / f"{i:06d}.png" for i in range(n)]
    _check_files(rgb_paths, "image_2")
    has_depth, has_inst = (d / "depth_2").is_dir(), (d / "instance_2").is_dir()
    depth_paths = [d / "depth_2" / f"{i:06d}.png" for i in range(n)]
    inst_paths = [d / "instance_2" / f"{i:06d}.png" for i in range(n)]
    if has_depth:
        _check_files(depth_paths, "depth_2")
    if has_inst:
        _check_files(inst_paths, "instance_2")
    height, width = _read_image(rgb_paths[0], None, "image_2").shape[:2]
    fmt.check_intrinsics(d / "calib.txt", width, height, K)
    odom, odom_src = _odometry_for(d, poses)
    gravity = _gravity_for(d, n)
    shape = (height, width)

    def load(i: int) -> Frame:
        rgb = _read_image(rgb_paths[i], shape, "image_2")
        depth = (_read_image(depth_paths[i], shape, "depth_2", sixteen_bit=True).astype(np.float32)
                 / np.float32(KITTI_DEPTH_SCALE)) if has_depth else np.zeros(shape, np.float32)
        inst = _read_image(inst_paths[i], shape, "instance_2").astype(np.int32) if has_inst else None
        return Frame(i, float(times[i]), rgb, depth, K, poses[i], inst, odom[i], None if gravity is None else gravity[i])

    return Sequence(name or seq, times, poses, K, width, height, odom, load, f"kitti:{d} ({odom_src})",
                    SceneKind.KITTI, gravity, rgb_paths.__getitem__)


def load_dataset(path: Path) -> Dataset:
    """Load a dataset folder written by `ssrloc scene`, a Replica scene folder or a KITTI odometry root.
    The scene kind is decided here, once: scene.json's `kind`, else the layout (KITTI `sequences/` or Replica)."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    meta = None
    if (root / "scene.json").is_file():
        meta = validate_scene_json(root / "scene.json")
    trav: dict[str, Sequence] = {}
    if (root / "sequences").is_dir():
        kind = SceneKind.KITTI
        seqs = sorted(p.name for p in (root / "sequences").iterdir() if p.is_dir())
        names = meta["traversals"] if meta else seqs
        if meta and len(names) != len(seqs):
            raise DatasetError(f"{root / 'scene.json'}: lists {len(names)} traversals, {root / 'sequences'} has {len(seqs)}")
        frames = (meta or {}).get("kitti_world_from_first_cam0", {})
        for seq, name in zip(seqs, names):
            w0 = np.asarray(frames[seq], np.float64) if seq in frames else None
            trav[name] = load_kitti_sequence(root, seq, name, w0)
    else:
        kind = SceneKind.parse(meta["kind"], f"{root / 'scene.json'}: kind") if meta else SceneKind.REPLICA
        if kind is SceneKind.KITTI:
            raise DatasetError(f"{root}: scene.json says kitti but there is no sequences/ folder")
        if (root / "traj.txt").is_file():
            trav[root.name] = load_replica_sequence(root, kind=kind)
        else:
            names = meta["traversals"] if meta else sorted(p.name for p in root.iterdir() if (p / "traj.txt").is_file())
            for name in names:
                trav[name] = load_replica_sequence(root / name, name, kind)
    if not trav:
        raise DatasetError(f"{root}: no Replica traj.txt or KITTI sequences/ found")
    if meta and SceneKind.parse(meta["kind"], f"{root / 'scene.json'}: kind") is not kind:
        raise DatasetError(f"{root / 'scene.json'}: kind {meta['kind']!r} does not match the {kind.value} layout")
    return Dataset(root, trav, meta, kind)


# ------------------------------------------------------------------ scene.json schema
_OBJECT_KEYS = {"id": int, "class": str, "colour": str, "material": str, "pattern": str, "latent": list,
                "centroid": list, "extent": list, "position": list, "yaw": (int, float)}


def validate_scene_json(path: Path) -> dict:
    """scene.json -> dict, checked: required keys with the right types, finite numbers, unique object ids."""
    path = Path(path)
    try:
        meta = json.loads(fmt.read_text(path))
    except (ValueError, RecursionError) as e:
        raise DatasetError(f"{path}: not JSON ({type(e).__name__}: {str(e)[:80]})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: expected a JSON object at the top")
    for key, typ in (("kind", str), ("traversals", list), ("objects", list)):
        if key not in meta:
            raise DatasetError(f"{path}: missing key {key!r}")
        if not isinstance(meta[key], typ):
            raise DatasetError(f"{path}: {key!r} must be a {typ.__name__}")
    SceneKind.parse(meta["kind"], f"{path}: kind")
    if not meta["traversals"] or not all(isinstance(t, str) and t and "/" not in t and not t.startswith(".")
                                         for t in meta["traversals"]):
        raise DatasetError(f"{path}: 'traversals' must be a non-empty list of folder names")
    seen = set()
    for i, o in enumerate(meta["objects"]):
        if not isinstance(o, dict):
            raise DatasetError(f"{path}: object {i} is not a JSON object")
        for key, typ in _OBJECT_KEYS.items():
            if key not in o:
                raise DatasetError(f"{path}: object {i} has no {key!r}")
            if not isinstance(o[key], typ) or isinstance(o[key], bool):
                raise DatasetError(f"{path}: object {i} {key!r} has the wrong type")
        for key in ("centroid", "extent", "position"):
            v = o[key]
            if len(v) != 3 or not all(isinstance(x, (int, float)) and np.isfinite(x) for x in v):
                raise DatasetError(f"{path}: object {i} {key!r} must be 3 finite numbers")
        if not all(isinstance(x, (int, float)) and np.isfinite(x) for x in o["latent"]):
            raise DatasetError(f"{path}: object {i} 'latent' must be finite numbers")
        if o["id"] in seen or o["id"] < 1:
            raise DatasetError(f"{path}: object {i} id {o['id']} is not a unique positive integer")
        seen.add(o["id"])
    return meta
