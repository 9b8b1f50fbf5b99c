"""Records shared by every stage (DESIGN §3)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One RGB-D frame.

    rgb : (H, W, 3) uint8; depth_m : (H, W) float32 metres (0 = no return); K : (3, 3);
    world_from_cam : (4, 4) ground truth, OpenCV camera axes, z-up world;
    instance_id : (H, W) int32 (0 = background) or None;
    odom_prev_from_cur : (4, 4) noisy relative motion since the previous frame, or None.
    """

    index: int
    timestamp_s: float
    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    world_from_cam: np.ndarray
    instance_id: np.ndarray | None = None
    odom_prev_from_cur: np.ndarray | None = None


@dataclass
class Sequence:
    """A traversal: frames loaded lazily by index, plus the metadata every stage needs.

    world_from_cam : (N, 4, 4) ground truth; odom_prev_from_cur : (N, 4, 4), row 0 identity.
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

    def __len__(self) -> int:
        return len(self.timestamps_s)

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range for sequence {self.name!r} of {len(self)}")
        return self.load_frame(i % len(self))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.load_frame(i)
