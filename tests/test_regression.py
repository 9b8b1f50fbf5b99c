"""APE regression bounds on fixed seeds (tracking mode, 1000 particles, seeds 0 and 1).

Measured on 2026-12-14 (2-core CPU); bounds = measured + tolerance, so a change that makes
localization worse fails CI:

    scene             method      dims  APE seed 0 / seed 1 [m]   mean    bound
    replica seed 0    full        512   0.0829 / 0.0816           0.0823  0.10
    replica seed 0    pca-image   8     0.0819 / 0.0840           0.0829  0.10
    replica seed 0    pca-image   4     0.0836 / 0.0827           0.0832  0.10
    kitti seed 0      full        512   0.8408 / 0.7826           0.8117  1.2
"""

import numpy as np
import pytest

from helpers import decoded_of, perceived_of
from ssrloc.experiments.localize import run_localization

BOUNDS = {
    ("replica", "full", None): 0.10,
    ("replica", "pca-image", 8): 0.10,
    ("replica", "pca-image", 4): 0.10,
    ("kitti", "full", None): 1.2,
}


@pytest.mark.parametrize("kind,method,dims", list(BOUNDS))
def test_ape_regression(kind, method, dims, request):
    root, omap, _ = request.getfixturevalue(f"default_{kind}")
    decoded = decoded_of(omap, method, [dims or 1])
    perceived = perceived_of(root)
    apes = [run_localization(perceived, decoded, particles=1000, seed=s).metrics.ape_rmse_m for s in (0, 1)]
    assert np.mean(apes) <= BOUNDS[(kind, method, dims)], apes
