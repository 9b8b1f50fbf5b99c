"""An example compression method (docs/extending.md): a seeded Gaussian random projection of the unit image
feature, the Johnson-Lindenstrauss baseline. One matrix serves every size (its first c columns are the c-dims
code), so it is nested: a container truncated to c dims decodes the c-dims vector.

    from ssrloc.compression import register_method
    register_method(RandomProjection())
    # then: ssrloc compress MAP --method rand-proj --dims 4,8,16 --out m.ssrz  (from a program that registered it,
    # or from any shell once a package declares it under the `ssrloc.methods` entry-point group)

The test suite registers it and runs the method contract on it (tests/test_docs.py).
"""

from __future__ import annotations

import numpy as np

from ssrloc.compression import Method


class RandomProjection(Method):
    name = "rand-proj"
    nested = True  # every size is a prefix of the largest
    prefix_projection = True  # ... computed by one projection (full_projection)

    def param_shapes(self, dims, feature_dim):
        # the quantization ranges the base class stores, plus this method's one matrix
        return {**super().param_shapes(dims, feature_dim), "rp.matrix": (feature_dim, max(dims))}

    def check_params(self, params, dims, feature_dim):
        bad = super().check_params(params, dims, feature_dim)  # shapes, finiteness, ranges
        if bad:
            return bad
        col = np.linalg.norm(params["rp.matrix"], axis=0)
        if not np.all((col > 0.2) & (col < 5.0)):  # N(0, 1/D) entries: each column has norm ~ 1
            return "'rp.matrix' has columns of implausible norm (forged or not a random projection)"
        return None

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress, views=None, ssr2_cfg=None):
        rng = np.random.default_rng(seed)  # every draw from the fit's own seed: same seed, same bytes
        d = features.shape[1]
        return {"rp.matrix": (rng.standard_normal((d, max(dims))) / np.sqrt(d)).astype(np.float32)}

    def project(self, params, features, text_emb, c):
        return self.full_projection(params, features, text_emb)[:, :c]

    def full_projection(self, params, features, text_emb):
        return (features @ params["rp.matrix"]).astype(np.float32)
