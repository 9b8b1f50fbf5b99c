"""Mapping: ConceptGraphs-style object maps with pluggable segmenters, feature and caption backends, and
the perception step the mapper and the robot share."""

from .captions import make_caption_backend
from .features import make_feature_backend
from .mapper import MapperConfig, ObjectMapper, build_map
from .objectmap import MapObject, MapViews, ObjectMap
from .perception import PerceptionConfig, corrupt_observations, embed_captions, perceive, perceive_sequence
from .quality import MapQuality, map_quality, observable_objects
from .segment import Detection, make_segmenter

__all__ = ["make_caption_backend", "make_feature_backend", "MapperConfig", "ObjectMapper", "build_map", "MapObject", "MapViews",
           "ObjectMap", "PerceptionConfig", "corrupt_observations", "embed_captions", "perceive", "perceive_sequence", "MapQuality",
           "map_quality", "observable_objects", "Detection", "make_segmenter"]
