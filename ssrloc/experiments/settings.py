"""The defaults every command shares (the command line and the library functions behind it): one place.
Stage settings (filter, mapper, perception, SSR training) are not here: they live in their stage's config
dataclass, per kind in `profile.py`."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Defaults:
    """Defaults of the command line and the library functions behind it (one place, every command)."""

    features: str = "sim"
    captions: str = "sim"
    segmenter: str = "auto"
    device: str = "cpu"  # torch pixel backends (efficientnet-lite0, hf:); LLMZip always codes on the CPU
    lm: str = "smollm2"
    text_model: str = "all-minilm-l6-v2"
    text_codec: str = "llmzip"
    method: str = "ssr"
    methods: tuple[str, ...] = ("full", "ssr", "pca-image", "ae-image", "pca-text", "pca-image+llmzip")
    vpr_methods: tuple[str, ...] = ("full", "ssr", "pca-image", "ae-image", "pca-text", "pca-image+llmzip", "jpeg", "jp2")
    demo_methods: tuple[str, ...] = ("full", "ssr", "pca-image", "pca-image+llmzip")
    quick_methods: tuple[str, ...] = ("full", "pca-image")
    dims: tuple[int, ...] = (4, 8, 16, 32)
    bits: int = 8
    particles: int = 2000
    max_particles: int = 200_000  # ~ 200k x 30 observations x 5 candidates x 4 B = 120 MB of working memory
    seeds: int = 2  # filter seeds per scene
    seed: int = 0
    mode: str = "global"  # tracking | global | kidnapped (DESIGN §8: the default of eval and demo)
    modes: tuple[str, ...] = ("tracking", "global")
    scenes: int = 1  # scene seeds per eval (with --kind); a DATASET argument is one scene


DEFAULTS = Defaults()
