"""APE regression bounds on fixed seeds (default scenes, seed 0; tracking; 2000 particles; filter seeds 0, 1).

Each bound is at most 25 % over the value measured on 2026-12-15 (2-core CPU; the KITTI rows re-measured on
2026-12-16 after the KITTI filter profile got inject_logweight = -10 and planar_z_noise = 0.3, in
`ssrloc eval --kind kitti --scenes 3`, docs/kitti/results.csv, scene 0) and each test states the control it
must beat, so a filter that ignores the map cannot pass:

    scene            method      dims  bits  APE seeds 0 / 1 [m]   mean     bound   control it must beat
    replica seed 0   full        512   32    0.1077 / 0.1060       0.1069   0.133   <= 0.5 x odometry-only (1.118 m)
    replica seed 0   pca-image   16    8     0.1090 / 0.1088       0.1089   0.136   <= 0.5 x odometry-only
    replica seed 0   ssr         16    8     0.1085 / 0.2994       0.2039   0.255   <= 0.5 x odometry-only
    kitti seed 0     full        512   32    (mean of seeds 0, 1)  0.7275   0.90    <= 0.5 x odometry-only (30.52 m)
    kitti seed 0     pca-image   16    8     (mean of seeds 0, 1)  0.8721   1.09    <= 0.5 x odometry-only
    kitti seed 0     ssr         16    8     (mean of seeds 0, 1)  0.7438   0.92    <= 0.5 x odometry-only

The SSR rows store their captions as UTF-8 here: LLMZip is lossless (tests/test_llmzip.py), so the decoded
captions, their embeddings and the APE are the same as with the LLMZip container, minus minutes of LM work.

Broken variants, checked once when the bounds were set and kept as a test: observation updates switched off
(odometry-only: 1.118 m / 30.52 m) and the map's descriptors shuffled among its objects (4.99 m / 143.8 m,
the KITTI figure from before planar_z_noise; the test re-checks both on every run)
both exceed every bound of their kind.
"""

import numpy as np
import pytest

from helpers import perceived_of
from ssrloc.compression import from_bytes
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.controls import shuffled
from ssrloc.experiments.localize import decode_map, run_localization

BOUNDS = {("replica", "full", None): 0.133, ("replica", "pca-image", 16): 0.136, ("replica", "ssr", 16): 0.255,
          ("kitti", "full", None): 0.90, ("kitti", "pca-image", 16): 1.09, ("kitti", "ssr", 16): 0.92}


def _ape(perceived, decoded, seeds=(0, 1), observe=True):
    return float(np.mean([run_localization(perceived, decoded, particles=2000, seed=s, mode="tracking",
                                           observe=observe).metrics.ape_rmse_m for s in seeds]))


@pytest.fixture(scope="module")
def scenes(default_replica, default_kitti):
    """Per kind: the perceived query (with caption embeddings), the map, and odometry-only's APE."""
    out = {}
    for kind, (root, omap, _) in (("replica", default_replica), ("kitti", default_kitti)):
        perceived = perceived_of(root, needs_text=True)
        full = _decoded(omap, "full", None)
        out[kind] = (perceived, omap, _ape(perceived, full, observe=False))
    return out


def _decoded(omap, method, dims):
    data, _ = compress_map(object_map=omap, method=method, dims=[dims or 1], bits=32 if method == "full" else 8,
                           text_codec="raw")
    return decode_map(from_bytes(data))


@pytest.mark.parametrize("kind,method,dims", list(BOUNDS))
def test_ape_regression(kind, method, dims, scenes):
    perceived, omap, odometry_only = scenes[kind]
    ape = _ape(perceived, _decoded(omap, method, dims))
    assert ape <= BOUNDS[(kind, method, dims)], ape
    assert ape <= 0.5 * odometry_only, (ape, odometry_only)


@pytest.mark.parametrize("kind", ["replica", "kitti"])
def test_bounds_catch_a_map_that_is_wrong(kind, scenes):
    """The bound fails for the full map with its descriptors shuffled among its objects, and for no updates."""
    perceived, omap, odometry_only = scenes[kind]
    assert odometry_only > BOUNDS[(kind, "full", None)]
    ape = _ape(perceived, shuffled(_decoded(omap, "full", None), np.random.default_rng(0)), seeds=(0,))
    assert ape > BOUNDS[(kind, "full", None)], ape
