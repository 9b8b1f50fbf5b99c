"""The on-disk layouts of a dataset, one object per format, shared by the writer (`write_scene`) and the readers:
every file name is written here once.

    Replica (NICE-SLAM / ConceptGraphs)             KITTI odometry
    T/results/frame%06d.jpg                         sequences/XX/image_2/%06d.png
    T/results/depth%06d.png  (uint16 / 6553.5)      sequences/XX/depth_2/%06d.png     (ours: uint16 / 256)
    T/instances/instance%06d.png (ours)             sequences/XX/instance_2/%06d.png  (ours)
    T/traj.txt, T/cam_params.json                   sequences/XX/calib.txt, times.txt; poses/XX.txt
    T/times.txt, odometry.txt, gravity.txt (ours)   sequences/XX/odometry.txt, gravity.txt (ours)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ReplicaLayout:
    """One Replica traversal folder."""

    dir: Path

    def rgb(self, i: int) -> Path:
        return self.dir / "results" / f"frame{i:06d}.jpg"

    def depth(self, i: int) -> Path:
        return self.dir / "results" / f"depth{i:06d}.png"

    def instance(self, i: int) -> Path:
        return self.dir / "instances" / f"instance{i:06d}.png"

    @property
    def image_dirs(self) -> tuple[Path, ...]:
        return self.dir / "results", self.dir / "instances"

    @property
    def instance_dir(self) -> Path:
        return self.dir / "instances"

    @property
    def traj(self) -> Path:
        return self.dir / "traj.txt"

    @property
    def cam_params(self) -> Path:
        return self.dir / "cam_params.json"

    @property
    def times(self) -> Path:
        return self.dir / "times.txt"

    @property
    def odometry(self) -> Path:
        return self.dir / "odometry.txt"

    @property
    def gravity(self) -> Path:
        return self.dir / "gravity.txt"


@dataclass(frozen=True)
class KittiLayout:
    """One KITTI odometry sequence under a root folder."""

    root: Path
    seq: str

    @property
    def dir(self) -> Path:
        return self.root / "sequences" / self.seq

    def rgb(self, i: int) -> Path:
        return self.dir / "image_2" / f"{i:06d}.png"

    def depth(self, i: int) -> Path:
        return self.dir / "depth_2" / f"{i:06d}.png"

    def instance(self, i: int) -> Path:
        return self.dir / "instance_2" / f"{i:06d}.png"

    @property
    def image_dirs(self) -> tuple[Path, ...]:
        return self.dir / "image_2", self.dir / "depth_2", self.dir / "instance_2"

    @property
    def depth_dir(self) -> Path:
        return self.dir / "depth_2"

    @property
    def instance_dir(self) -> Path:
        return self.dir / "instance_2"

    @property
    def calib(self) -> Path:
        return self.dir / "calib.txt"

    @property
    def times(self) -> Path:
        return self.dir / "times.txt"

    @property
    def poses(self) -> Path:
        return self.root / "poses" / f"{self.seq}.txt"

    @property
    def odometry(self) -> Path:
        return self.dir / "odometry.txt"

    @property
    def gravity(self) -> Path:
        return self.dir / "gravity.txt"
