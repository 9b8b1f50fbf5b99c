"""Small helpers the tests share (imported as `from helpers import ...`)."""

from __future__ import annotations

import numpy as np

from ssrloc.compression import from_bytes, load_text_embedder
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.localize import decode_map, open_query, perceive_query
from ssrloc.mapping import MapObject, ObjectMap


def container_of(omap, method: str, dims: list[int], bits: int = 8):
    data, _ = compress_map(object_map=omap, method=method, dims=dims, bits=bits)
    return from_bytes(data)


def regression_decoded(omap, method: str, dims: int | None):
    """A map as the APE regression rows decode it: 8-bit vectors (full: 32-bit), captions as UTF-8 (LLMZip is
    lossless, so the APE is the same minus the LM work)."""
    data, _ = compress_map(object_map=omap, method=method, dims=[dims or 1], bits=32 if method == "full" else 8,
                           text_codec="raw")
    return decode_map(from_bytes(data))


def decoded_of(omap, method: str, dims: list[int], bits: int = 8, at: int | None = None):
    return decode_map(container_of(omap, method, dims, bits), at)


def perceived_of(root, needs_text: bool = False):
    ds, seq, prof = open_query(root, None)
    return perceive_query(ds, seq, prof, embedder=load_text_embedder() if needs_text else None)


CLASSES = ["chair", "table", "lamp", "sofa", "plant", "shelf", "vase", "rug"]


def synthetic_map(rng, n, seed, d=64, captions: bool = False):
    """An n-object map of 8 classes shared by every such map (as real scenes share object classes), with
    `sim`-style features of dimension d; captions name the class when asked."""
    cls = rng.integers(0, 8, n)
    centres = np.random.default_rng(12345).normal(0, 1, (8, d))
    feats = centres[cls] + 0.3 * rng.normal(0, 1, (n, d))
    objs = [MapObject(i + 1, f"a {CLASSES[c]}" if captions else "", rng.uniform(-5, 5, 3), rng.uniform(0.2, 1.0, 3), 3)
            for i, c in enumerate(cls)]
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    return ObjectMap(objs, feats.astype(np.float32), "sim", "sim", "", {"kind": "replica", "seed": seed})
