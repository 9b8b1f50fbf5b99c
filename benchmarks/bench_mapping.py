"""Mapping frames/s with sim and efficientnet-lite0 features on the default replica scene."""
import tempfile
from pathlib import Path

from ssrloc import pipeline

with tempfile.TemporaryDirectory() as d:
    pipeline.make_dataset("replica", 0, Path(d) / "ds")
    for feats in ("sim", "efficientnet-lite0"):
        _, s = pipeline.map_dataset(Path(d) / "ds", None, feats, "sim")
        print(f"{feats:20s} {s['frames_per_s']:6.1f} frames/s  recovered {s['recovered']:.2f} spurious {s['spurious']:.2f} "
              f"median centroid err {s['median_centroid_error_m']:.3f} m ({s['objects']} objects)")
