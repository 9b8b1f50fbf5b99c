"""Compression: LLMZip captions, SSR and baseline vector codecs, the `.ssrz` container."""

from .container import build_container, decode_container, from_bytes, read_container, write_container
from .methods import METHODS, MapCodec, fit
from .retrieval import retrieval_metrics, similarity_replication
from .text import TEXT_CODECS, load_text_codec, load_text_embedder

__all__ = ["build_container", "decode_container", "from_bytes", "read_container", "write_container", "METHODS",
           "MapCodec", "fit", "retrieval_metrics", "similarity_replication", "TEXT_CODECS", "load_text_codec",
           "load_text_embedder"]
