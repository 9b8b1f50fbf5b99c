"""Scene generation and mapping frames/s with map quality, on the default 90-object room and the default 500 m
street window (scene seed 0), sim features; then efficientnet-lite0 on the room, in one run:

- `package`: the CNN as the efficientnet_lite_pytorch module runs it (batch norms apart, NCHW) — the mapper before
  issue 50;
- `torch folded`: batch norms folded into the convolutions, channels-last, run by torch (issue 50's first step;
  `engine="torch"`);
- `onnxruntime`: the same folded network exported to ONNX and run by ONNX Runtime, as `ssrloc map --features
  efficientnet-lite0` runs it on the CPU now, no feature cache;
- `cold cache`: the same with an empty feature cache (computed and written);
- `warm cache`: the same again, every feature read from the cache.

The maps of `onnxruntime`, `cold cache` and `warm cache` must be identical (features bit for bit, same objects); the
`package` and `torch folded` maps are compared to it by their largest feature difference and their objects.

    python benchmarks/bench_mapping.py [--kinds replica,kitti] [--no-cnn] [--cnn-kind replica] [--rounds 2]

The CNN runs go in interleaved rounds and each shows its best frames/s (the machine's load drifts between runs).
"""
import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from ssrloc.experiments.make_map import map_dataset  # noqa: E402
from ssrloc.experiments.make_scene import make_dataset  # noqa: E402
from ssrloc.experiments.profile import load_profile  # noqa: E402
from ssrloc.mapping import build_map, make_caption_backend, make_segmenter  # noqa: E402
from ssrloc.mapping.features import CachedFeatures, EfficientNetFeatures, _efficientnet  # noqa: E402
from ssrloc.scenes import load_dataset  # noqa: E402


class PackageModel:
    """The package's module as the mapper ran it before (extract_features + mean, NCHW)."""

    def __init__(self, model):
        self.model = model

    def __call__(self, x):
        return self.model.extract_features(x.contiguous()).mean(dim=(2, 3))


def cnn_runs(root: Path, cache: Path, rounds: int) -> None:
    ds = load_dataset(root)
    seq, prof = ds.traversal(None, "map"), load_profile(ds.kind)
    ort = EfficientNetFeatures("lite0", engine="onnxruntime")
    folded = EfficientNetFeatures("lite0", engine="torch")
    package = EfficientNetFeatures("lite0", engine="torch")
    package.model = PackageModel(_efficientnet("lite0")[0])
    maps, rates, counts = {}, {}, {}
    labels = ("package", "torch folded", "onnxruntime", "cold cache", "warm cache")
    for r in range(rounds):  # interleaved rounds, the best of each: the shared machine's load drifts
        cached = CachedFeatures(ort, cache / f"round{r}")
        for label, fb in zip(labels, (package, folded, ort, cached, cached)):
            t = time.perf_counter()
            omap = build_map(seq, make_segmenter("auto", ds.truth, seq.name), fb, make_caption_backend("sim", ds.truth),
                             np.random.default_rng(0), prof.mapper, prof.perception)
            rate = len(seq) / (time.perf_counter() - t)
            maps[label], rates[label] = omap, max(rate, rates.get(label, 0.0))
            if fb is cached:
                counts[label] = f"  (cache: {cached.hits} read, {cached.misses} computed)"
                cached.hits = cached.misses = 0
    for label in labels:
        print(f"{ds.kind.value:8s} map efficientnet-lite0 {label:12s}: {rates[label]:6.2f} frames/s "
              f"({rates[label] / rates['package']:4.1f}x the package's)  {len(maps[label])} objects{counts.get(label, '')}",
              flush=True)
    ref = maps["onnxruntime"]
    for label in ("cold cache", "warm cache"):
        m = maps[label]
        same = len(m) == len(ref) and np.array_equal(m.features, ref.features) and \
            np.array_equal(np.array([o.centroid for o in m.objects]), np.array([o.centroid for o in ref.objects]))
        print(f"  {label} map identical to the uncached map: {same}")
    for label in ("package", "torch folded"):
        p = maps[label]
        if len(p) == len(ref):
            print(f"  {label} vs onnxruntime: same {len(p)} objects, largest feature difference "
                  f"{np.abs(p.features - ref.features).max():.2e}")
        else:
            print(f"  {label} vs onnxruntime: {len(p)} vs {len(ref)} objects")


ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--kinds", default="replica,kitti")
ap.add_argument("--no-cnn", action="store_true", help="skip the efficientnet-lite0 runs")
ap.add_argument("--cnn-kind", default="replica", help="the kind whose scene the CNN runs map")
ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the CNN runs (the best of each is shown)")
a = ap.parse_args()
with tempfile.TemporaryDirectory() as d:
    for kind in a.kinds.split(","):
        root = Path(d) / kind
        t = time.perf_counter()
        s = make_dataset(kind=kind, seed=0, out=root)
        dt = time.perf_counter() - t
        frames = sum(s.frames.values())
        print(f"{kind:8s} scene: {s.objects} objects, {frames} frames ({s.length_m} m) rendered+written at "
              f"{frames / dt:.1f} frames/s", flush=True)
        _, m = map_dataset(dataset=root, out=None, features="sim")
        print(f"{kind:8s} map sim: {m.frames_per_s:6.1f} frames/s  {m.objects} objects  recovered "
              f"{m.recovered:.3f} spurious {m.spurious:.3f} median centroid error {m.median_centroid_error_m:.3f} m "
              f"({m.found}/{m.observable} observable of {m.gt_objects})", flush=True)
        if not a.no_cnn and kind == a.cnn_kind:
            cnn_runs(root, Path(d) / "features", a.rounds)
