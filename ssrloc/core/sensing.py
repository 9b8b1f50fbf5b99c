"""The simulated robot's sensors, stated: odometry drift, gravity estimate, depth noise, detector errors.

A generated dataset writes these settings into `scene.json` (`"sensing"`), so every figure it produces
says how the robot sensed; the scene generator applies odometry, gravity and depth noise when it writes
the files, the `sim` detector (mapping/) applies the detector errors when it reads the frames. Each part
can be switched off for ablation (`ssrloc scene --ideal odometry,gravity,depth,detector`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from .errors import DatasetError, UsageError
from .types import SceneKind


@dataclass(frozen=True)
class OdometryNoise:
    """Per step (frame) of translation t (m) and rotation θ (rad):
        σ_trans = trans_per_m·|t| + trans_floor_m,  σ_rot = rot_per_rad·|θ| + rot_per_m·|t| + rot_floor_rad,
    plus slow biases: a scale error on translation and a yaw drift per metre (each a constant drawn per
    traversal, N(0, *_sigma), plus a random walk, *_walk per √m), and a scale error on the yaw turned
    (yaw_scale_sigma: visual-inertial odometry errs while the camera turns in place, where no metre is
    travelled). The floors are per frame: a faster camera accumulates more of them per second."""

    enabled: bool = True
    trans_per_m: float = 0.02
    trans_floor_m: float = 0.002
    rot_per_rad: float = 0.02
    rot_per_m: float = 0.002
    rot_floor_rad: float = 0.001
    scale_bias_sigma: float = 0.02  # translation scale error (fraction)
    yaw_bias_sigma_rad_per_m: float = 0.006  # yaw drift per metre travelled
    yaw_bias_walk: float = 0.002  # random walk of that drift, per sqrt(metre)
    yaw_scale_sigma: float = 0.0  # yaw error per radian turned (a constant per traversal)


@dataclass(frozen=True)
class GravityNoise:
    """The measured gravity direction (an accelerometer's, low-passed): the true direction rotated by a
    slowly varying bias (σ bias_sigma_rad, correlation `bias_steps` frames) plus white noise σ sigma_rad."""

    enabled: bool = True
    sigma_rad: float = 0.004
    bias_sigma_rad: float = 0.008
    bias_steps: int = 30


@dataclass(frozen=True)
class DepthNoise:
    """Indoor `kinect`: σ(z) = a + b (z − 0.4)² (Nguyen et al. 2012, structured light). Outdoor `stereo`:
    σ(z) = z² σ_d / (f B) for a disparity noise σ_d (pixels) at focal length f and baseline B. Both drop a
    share of pixels (no return) and quantize to the 16-bit PNG of the layout."""

    enabled: bool = True
    model: str = "kinect"
    a_m: float = 0.0012
    b_per_m: float = 0.0019
    disparity_sigma_px: float = 0.3
    baseline_m: float = 0.54
    dropout: float = 0.02


@dataclass(frozen=True)
class DetectorNoise:
    """The `sim` detector over ground-truth instance masks: misses (more for small or cut-off masks),
    false positives (Poisson per frame, blobs on the background), masks eroded or dilated by up to
    `mask_jitter_px`, over-segmentation (a mask split in two) and under-segmentation (two touching masks
    merged)."""

    enabled: bool = True
    miss_rate: float = 0.08
    small_miss_rate: float = 0.3  # extra miss probability for masks under `small_px`
    small_px: int = 400
    false_positives_per_frame: float = 0.3
    mask_jitter_px: int = 1
    split_rate: float = 0.04
    merge_rate: float = 0.04


@dataclass(frozen=True)
class Sensing:
    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    gravity: GravityNoise = field(default_factory=GravityNoise)
    depth: DepthNoise = field(default_factory=DepthNoise)
    detector: DetectorNoise = field(default_factory=DetectorNoise)

    PARTS = ("odometry", "gravity", "depth", "detector")

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(data: dict, where: str = "scene.json") -> "Sensing":
        if not isinstance(data, dict):
            raise DatasetError(f"{where}: 'sensing' is not an object")
        parts = {}
        for f in fields(Sensing):
            cls = type(getattr(Sensing(), f.name))
            sub = data.get(f.name, {})
            if not isinstance(sub, dict):
                raise DatasetError(f"{where}: sensing.{f.name} is not an object")
            known = {x.name: x for x in fields(cls)}
            kw = {}
            for k, v in sub.items():
                if k not in known:
                    raise DatasetError(f"{where}: sensing.{f.name}.{k} is unknown")
                default = getattr(cls(), k)
                if isinstance(default, bool) != isinstance(v, bool) or \
                        (isinstance(default, (int, float)) and not isinstance(v, (int, float))) or \
                        (isinstance(default, str) and not isinstance(v, str)):
                    raise DatasetError(f"{where}: sensing.{f.name}.{k} has the wrong type")
                if isinstance(v, (int, float)) and not isinstance(v, bool) and not (v == v and v >= 0):
                    raise DatasetError(f"{where}: sensing.{f.name}.{k} must be a non-negative number")
                kw[k] = type(default)(v)
            parts[f.name] = cls(**kw)
        return Sensing(**parts)

    def without(self, parts) -> "Sensing":
        """A copy with the named parts switched off (ablation): odometry, gravity, depth, detector, all."""
        parts = set(parts)
        unknown = parts - set(self.PARTS) - {"all"}
        if unknown:
            raise UsageError(f"unknown sensor part(s) {sorted(unknown)}; choose from {', '.join(self.PARTS)}, all", param="ideal")
        if "all" in parts:
            parts = set(self.PARTS)
        return replace(self, **{p: replace(getattr(self, p), enabled=False) for p in parts})


def default_sensing(kind: SceneKind, motion: str = "walk") -> Sensing:
    """Realistic defaults per kind: a handheld RGB-D camera with VIO indoors (10 Hz walking; at 30 Hz handheld
    the per-frame floors are a third as large per frame and turning in place costs yaw); a car with
    visual/wheel odometry and a stereo camera outdoors."""
    if motion == "handheld":
        return Sensing(odometry=OdometryNoise(trans_floor_m=0.0007, rot_floor_rad=0.0004, yaw_scale_sigma=0.015))
    if kind is SceneKind.KITTI:
        return Sensing(
            odometry=OdometryNoise(trans_per_m=0.01, trans_floor_m=0.005, rot_per_rad=0.01, rot_per_m=0.0002,
                                   rot_floor_rad=0.0005, scale_bias_sigma=0.015, yaw_bias_sigma_rad_per_m=0.0003,
                                   yaw_bias_walk=0.0001),
            gravity=GravityNoise(sigma_rad=0.002, bias_sigma_rad=0.004, bias_steps=50),
            depth=DepthNoise(model="stereo", disparity_sigma_px=0.3, baseline_m=0.54, dropout=0.05),
            detector=DetectorNoise(small_px=150))
    return Sensing()
