"""Small helpers the tests share (imported as `from helpers import ...`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ssrloc.compression import from_bytes, load_text_embedder
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.localize import Perceived, decode_map, open_query, perceive_query
from ssrloc.mapping import MapObject, ObjectMap, embed_captions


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


_PERCEIVED: dict[str, Perceived] = {}


def perceived_of(root, needs_text: bool = False) -> Perceived:
    """The query traversal of the dataset at `root`, perceived once per test process (perception draws from its own
    seeded generator, so a second `perceive_query` gives the same observations): each call gets its own observation
    records, with caption embeddings when `needs_text`."""
    key = str(Path(root).resolve())
    if key not in _PERCEIVED:
        ds, seq, prof = open_query(root, None)
        _PERCEIVED[key] = perceive_query(ds, seq, prof)
    p = _PERCEIVED[key]
    obs = [replace(o) for o in p.observations]
    if needs_text:
        embed_captions(obs, load_text_embedder())
    return replace(p, observations=obs)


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


def check_method_contract(method: str, feats: np.ndarray, embedder) -> None:
    """The registry's rules hold in what a method does (every built-in, and the example method of
    docs/extending.md): a nested method's prefix is the same vector a container truncated to it decodes; a
    caption method's match vector moves with its caption and no other method's does; the reference stores the
    whole feature at 32 bits whatever is asked. feats: (40, D) unit rows."""
    from ssrloc.compression import METHODS, SSRConfig, fit

    m = METHODS[method]
    captions = [f"a {c} thing" for c in ("red", "blue", "green", "grey") * 10]
    text = embedder.embed(captions)
    codec = fit(method, feats, text, [4, 8] if m.nested else [4], bits=8, ssr_cfg=SSRConfig(epochs=3), seed=1)
    if m.reference:
        assert codec.dims == (feats.shape[1],) and codec.bits == 32
    c = max(codec.dims)
    vec = codec.decode_vectors(codec.encode_vectors(feats, text, c), c)
    if m.nested:  # the first 4 of the 8 stored dims are the 4-dim vector (within one quantization step)
        v4 = codec.decode_vectors(codec.encode_vectors(feats, text, 4), 4)
        step = (codec.params["q.hi8"] - codec.params["q.lo8"])[:4] / 255
        assert np.all(np.abs(vec[:, :4] - v4) <= step + 1e-6)
    other = text[::-1].copy()
    moved = np.linalg.norm(codec.match_vectors(vec, text) - codec.match_vectors(vec, other), axis=1).max() \
        if m.uses_caption else 0.0
    assert (moved > 0.1) == m.uses_caption, moved
    q_same = codec.query(feats[:5], text[:5], c)
    q_other = codec.query(feats[:5], other[:5], c)
    assert (np.abs(q_same - q_other).max() > 1e-3) == (m.uses_caption or m.needs_text)
