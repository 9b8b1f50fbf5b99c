"""Camera constants of the real datasets and the fixed frame conventions (DESIGN §2)."""

from __future__ import annotations

import numpy as np

from .geometry import make_pose

# Replica (NICE-SLAM) full intrinsics: width, height, fx, fy, cx, cy.
REPLICA_FULL = (1200, 680, 600.0, 600.0, 599.5, 339.5)
REPLICA_DEPTH_SCALE = 6553.5  # depth PNG units per metre
# KITTI odometry sequence 00, camera 2 (P2 of calib.txt), and its baseline to camera 0.
KITTI_FULL = (1241, 376, 718.856, 718.856, 607.1928, 185.2157)
KITTI_P2_TX = 45.38225  # P2[0, 3], pixels * metres
KITTI_P1_TX = -386.1448  # P1[0, 3] (camera 1, grey right)
KITTI_P3_TX = -337.2877  # P3[0, 3] (camera 3, colour right)
KITTI_STEREO_BASELINE_M = 0.54
KITTI_CAMERA_HEIGHT_M = 1.65
KITTI_DEPTH_SCALE = 256.0  # depth_2 PNG units per metre (KITTI depth-completion convention)
# KITTI's velodyne-to-camera-0 calibration `Tr` of sequence 00 (calib.txt), row-major 3x4.
KITTI_TR_VELO_TO_CAM0 = np.array([
    [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02],
    [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02],
    [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
])

WORLD_FROM_KITTI = make_pose(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
                             np.array([0.0, 0.0, KITTI_CAMERA_HEIGHT_M]))
"""Fixed rigid transform from the KITTI camera-0 reference frame (x right, y down, z forward, origin at
the first camera) to our z-up world with the ground plane at z = 0 (camera 1.65 m above the road)."""


def intrinsics(full: tuple, scale: float) -> tuple[int, int, np.ndarray]:
    """(width, height, K (3, 3)) of a full-resolution camera downscaled by `scale` (pixel-centre aware)."""
    w, h, fx, fy, cx, cy = full
    K = np.array([[fx / scale, 0.0, (cx + 0.5) / scale - 0.5], [0.0, fy / scale, (cy + 0.5) / scale - 0.5], [0.0, 0.0, 1.0]])
    return int(round(w / scale)), int(round(h / scale)), K
