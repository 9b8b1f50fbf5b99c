"""Small helpers the tests share (imported as `from helpers import ...`)."""

from __future__ import annotations

from ssrloc.compression import from_bytes, load_text_embedder
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.localize import decode_map, open_query, perceive_query


def container_of(omap, method: str, dims: list[int], bits: int = 8):
    data, _ = compress_map(object_map=omap, method=method, dims=dims, bits=bits)
    return from_bytes(data)


def decoded_of(omap, method: str, dims: list[int], bits: int = 8, at: int | None = None):
    return decode_map(container_of(omap, method, dims, bits), at)


def perceived_of(root, needs_text: bool = False):
    ds, seq, prof = open_query(root, None)
    return perceive_query(ds, seq, prof, embedder=load_text_embedder() if needs_text else None)
