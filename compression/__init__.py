"""Compression: LLMZip captions, SSR and baseline codecs, the `.ssrz` container and its byte accounting."""

from .container import (ByteStats, Container, DecodedMap, build_container, byte_stats, decode_captions, decode_container,
                        from_bytes, read_container, to_bytes)
from .codecfile import SharedCodec, codec_from_bytes, codec_to_bytes, read_codec
from .methods import IMAGE_METHODS, METHODS, VECTOR_METHODS, MapCodec, Method, fit, get_method
from .retrieval import ranking_metrics, retrieval_metrics, similarity_replication
from .ssr import SSRConfig
from .text import TEXT_CODECS, load_text_codec, load_text_embedder

__all__ = ["ByteStats", "Container", "DecodedMap", "build_container", "byte_stats", "decode_captions", "decode_container",
           "from_bytes", "read_container", "to_bytes", "IMAGE_METHODS", "METHODS", "VECTOR_METHODS", "MapCodec", "Method",
           "fit", "get_method", "ranking_metrics", "retrieval_metrics", "similarity_replication", "SSRConfig", "TEXT_CODECS",
           "load_text_codec", "load_text_embedder", "SharedCodec", "codec_from_bytes", "codec_to_bytes", "read_codec"]
