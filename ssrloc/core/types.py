"""Records shared by every stage (DESIGN §3, §6): frames, sequences, the scene kind, per-frame observations."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np

from .errors import UsageError

if TYPE_CHECKING:  # sensing imports this module
    from .sensing import OdometryNoise


class SceneKind(str, enum.Enum):
    """The kind of a scene: read once from the dataset (scene.json or its layout), then passed as this enum."""

    REPLICA = "replica"  # one furnished room, handheld RGB-D camera
    APARTMENT = "apartment"  # several connected rooms, handheld RGB-D camera
    BUILDING = "building"  # a floor of near-identical rooms in a row (offices, hotel rooms, classrooms)
    KITTI = "kitti"  # a street along a driving path, car-mounted camera

    @property
    def outdoor(self) -> bool:
        return self is SceneKind.KITTI

    @classmethod
    def parse(cls, value: "str | SceneKind", param: str = "kind") -> "SceneKind":
        try:
            return cls(value)
        except ValueError:
            raise UsageError(f"unknown scene kind {value!r}; choose one of {', '.join(k.value for k in cls)}",
                             param=param) from None


class LocalizationMode(str, enum.Enum):
    """How the filter starts: at the true first pose (tracking), nowhere (global), or tracking and then
    carried elsewhere unseen by odometry (kidnapped)."""

    TRACKING = "tracking"
    GLOBAL = "global"
    KIDNAPPED = "kidnapped"


@dataclass(frozen=True)
class Frame:
    """One RGB-D frame.

    rgb : (H, W, 3) uint8; depth_m : (H, W) float32 metres (0 = no return); K : (3, 3);
    world_from_cam : (4, 4) ground truth, OpenCV camera axes, z-up world;
    instance_id : (H, W) int32 (0 = background) or None;
    odom_prev_from_cur : (4, 4) noisy relative motion since the previous frame, or None;
    gravity_cam : (3,) unit vector, the measured direction of gravity ("down") in the camera frame, or None.
    """

    index: int
    timestamp_s: float
    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    world_from_cam: np.ndarray
    instance_id: np.ndarray | None = None
    odom_prev_from_cur: np.ndarray | None = None
    gravity_cam: np.ndarray | None = None


@dataclass
class Sequence:
    """A traversal: frames loaded lazily by index, plus the metadata every stage needs.

    world_from_cam : (N, 4, 4) ground truth; odom_prev_from_cur : (N, 4, 4), row 0 identity;
    gravity_cam : (N, 3) measured gravity directions in the camera frame (None: the dataset has no IMU,
    the filter then takes roll and pitch from the ground truth and says so).
    """

    name: str
    timestamps_s: np.ndarray
    world_from_cam: np.ndarray
    K: np.ndarray
    width: int
    height: int
    odom_prev_from_cur: np.ndarray
    load_frame: Callable[[int], Frame] = field(repr=False)
    source: str = ""
    kind: SceneKind = SceneKind.REPLICA
    gravity_cam: np.ndarray | None = None
    rgb_path: Callable[[int], Path] | None = field(default=None, repr=False)  # the frame's image file, if any
    # the odometry's stated accuracy (an ssrloc.core.sensing.OdometryNoise: scene.json's sensing, or the default drift
    # it was synthesized with); None: not stated (a user's odometry.txt), the filter then keeps its own constants
    odometry_noise: OdometryNoise | None = None

    def __len__(self) -> int:
        return len(self.timestamps_s)

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range for sequence {self.name!r} of {len(self)}")
        return self.load_frame(i % len(self))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.load_frame(i)


@dataclass
class FrameObservations:
    """What the robot perceives in one frame (the output of `mapping.perceive_sequence`, the input of `mcl`).

    centroids_cam : (J, 3) metres, OpenCV camera frame; features : (J, D) float32 unit rows;
    captions : J strings; caption_emb : (J, T) float32 or None; gt_ids : (J,) int64 (-1 where unknown).
    """

    centroids_cam: np.ndarray
    features: np.ndarray
    captions: list[str]
    caption_emb: np.ndarray | None
    gt_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.centroids_cam)


Progress = Callable[[str, int, int], None] | None
"""A progress callback: (label, done, total). Library code calls it; the CLI draws bars."""


def progress_for(progress: Progress, label: str) -> Callable[[int, int], None] | None:
    """A (done, total) callback bound to one label, or None."""
    return (lambda i, n: progress(label, i, n)) if progress else None
