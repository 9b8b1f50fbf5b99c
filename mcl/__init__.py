"""MCL: particle filter against the decompressed map, APE, trajectories, rerun logging."""

from .filter import MCLConfig, ParticleFilter
from .localize import FilterMap, LocalizationResult, QueryFrame, localize, unexplained_share, write_trajectories
from .metrics import TrajectoryMetrics, ape_rmse, trajectory_metrics
from .resampling import systematic_resample

__all__ = ["MCLConfig", "ParticleFilter", "FilterMap", "QueryFrame", "LocalizationResult", "localize", "unexplained_share", "write_trajectories", "TrajectoryMetrics",
           "ape_rmse", "trajectory_metrics", "systematic_resample"]
