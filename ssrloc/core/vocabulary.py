"""The closed vocabulary of simulated scenes: object classes, colours, materials, surface patterns.

Shared by the scene generator (which builds objects from it) and by the simulated sensors in `mapping/`
(which describe and embed those objects). Adding a class means adding it here and giving the generator a
builder for it.
"""

from __future__ import annotations

LATENT_DIM = 8  # size of the hidden per-instance appearance latent

COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (180, 40, 40), "blue": (40, 70, 170), "green": (50, 140, 60), "white": (225, 225, 220),
    "black": (35, 35, 38), "grey": (128, 128, 130), "brown": (110, 70, 40), "yellow": (215, 190, 50),
    "orange": (220, 120, 40), "beige": (210, 190, 150), "purple": (110, 60, 140), "teal": (40, 140, 140),
}
MATERIALS = ("wood", "metal", "fabric", "plastic", "leather", "glass", "ceramic", "stone")
PATTERNS = ("plain", "stripes", "checker", "grain")

INDOOR_CLASSES = ("table", "desk", "chair", "armchair", "sofa", "bookshelf", "cabinet", "bed", "floor lamp",
                  "potted plant", "monitor", "stool", "vase", "trash bin", "tv stand")
STREET_CLASSES = ("car", "pole", "traffic sign", "tree", "trash bin", "building", "bench")
ALL_CLASSES = tuple(sorted(set(INDOOR_CLASSES) | set(STREET_CLASSES)))

# Classes a detector or captioner confuses with each other (look-alike shapes), both directions.
CONFUSABLE: dict[str, tuple[str, ...]] = {
    "chair": ("armchair", "stool"), "armchair": ("chair", "sofa"), "sofa": ("armchair", "bed"),
    "stool": ("chair", "trash bin"), "table": ("desk", "tv stand"), "desk": ("table",),
    "cabinet": ("tv stand", "bookshelf"), "tv stand": ("cabinet", "table"), "bookshelf": ("cabinet",),
    "bed": ("sofa",), "floor lamp": ("pole",), "potted plant": ("vase",), "vase": ("potted plant", "trash bin"),
    "trash bin": ("stool", "vase"), "monitor": ("tv stand",), "car": ("building",), "pole": ("traffic sign",),
    "traffic sign": ("pole",), "tree": ("pole",), "building": ("car",), "bench": ("table",),
}
