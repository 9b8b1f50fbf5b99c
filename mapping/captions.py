"""Caption backends (DESIGN §4) and the per-object caption unification.

- `sim`: a simulated VLM: attribute templates with paraphrase and VLM-like errors (wrong colour,
  missing attribute, synonym) at configurable rates. Two short lines, like the paper's prompt asks.
- `hf:<id or path>`: a transformers image-to-text model (BLIP, ViT-GPT2, SmolVLM, LLaVA, ...), the prompt
  configurable (default "describe the image in two lines").
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from ssrloc.core.errors import BackendError, UsageError
from ssrloc.core.truth import CAPTION_DETAILS, SceneTruth
from ssrloc.core.types import Frame
from ssrloc.core.vocabulary import COLOURS, CONFUSABLE

from .features import crop, torch_device
from .segment import Detection

DEFAULT_PROMPT = "describe the image in two lines"

SYNONYMS = {
    "sofa": ["couch", "settee"], "table": ["dining table", "coffee table"], "desk": ["work desk", "writing desk"],
    "chair": ["seat", "dining chair"], "armchair": ["lounge chair", "easy chair"], "bookshelf": ["bookcase", "shelf unit"],
    "cabinet": ["cupboard", "storage cabinet"], "bed": ["double bed", "bed frame"], "floor lamp": ["standing lamp", "lamp"],
    "potted plant": ["house plant", "plant in a pot"], "monitor": ["computer screen", "display"], "stool": ["bar stool", "round stool"],
    "vase": ["flower vase", "jar"], "trash bin": ["waste bin", "garbage can"], "tv stand": ["media console", "tv cabinet"],
    "car": ["parked car", "sedan"], "pole": ["post", "street pole"], "traffic sign": ["road sign", "street sign"],
    "tree": ["street tree", "leafy tree"], "building": ["house", "facade"], "bench": ["park bench", "wooden bench"],
}
MATERIAL_ADJ = {"wood": "wooden", "metal": "metal", "fabric": "fabric", "plastic": "plastic", "leather": "leather",
                "glass": "glass", "ceramic": "ceramic", "stone": "stone"}
SECOND_LINES = [
    "It stands {where} in the {place}.", "It is placed {where}.", "The {noun} is {where} in the {place}.",
    "It sits {where}, partly in view.", "Seen {where}, it looks {state}.",
]
WHERE = ["near the wall", "in the corner", "by the window", "close to the camera", "in the background", "next to other furniture"]
STATE = ["clean", "well kept", "slightly worn", "new"]


@dataclass(frozen=True)
class SimCaptionConfig:
    """Error rates of the simulated VLM; each grows with what makes a view hard (far, small, cut off)."""

    wrong_colour: float = 0.05  # + far_colour at 6 m and beyond (colour under poor light / low resolution)
    far_colour: float = 0.15
    confuse_class: float = 0.04  # a look-alike class (CONFUSABLE), + small_confuse for small masks
    small_confuse: float = 0.15
    missing_attribute: float = 0.12  # + cut_missing when the object is cut off by the image border
    cut_missing: float = 0.35
    synonym: float = 0.25


@dataclass(frozen=True)
class View:
    """What a captioner knows of one view of an object."""

    gt_id: int | None  # None: a simulated false positive
    area: int
    distance_m: float
    cut: bool  # touches the image border
    crop: np.ndarray | None = None


class SimCaptioner:
    """Simulated VLM over the scene's ground-truth attributes, describing what each view shows: colour
    errors grow with distance, look-alike classes get confused in small views, attributes go missing when
    the object is cut off. Two short lines, as the paper's prompt asks."""

    name = "sim"

    def __init__(self, truth: SceneTruth | None, cfg: SimCaptionConfig = SimCaptionConfig()):
        if truth is None:
            raise UsageError("sim needs a simulated dataset (a scene.json of ground-truth objects)", param="captions")
        self.cfg = cfg
        self._objs = {o.id: o for o in truth.objects}
        self._place = truth.place
        if truth.caption_detail not in CAPTION_DETAILS:
            raise UsageError(f"detail {truth.caption_detail!r} is not one of {', '.join(CAPTION_DETAILS)}",
                             param="caption_detail")
        self.detail = truth.caption_detail
        self._neighbour = _nearest_neighbours(truth.objects) if self.detail == "relations" else {}
        self._colours = sorted(COLOURS)
        self._classes = sorted({o.cls for o in truth.objects}) or ["object"]

    def caption_view(self, view: View, rng: np.random.Generator) -> str:
        c = self.cfg
        if view.gt_id is None:  # a false positive: a vague description of some background
            cls = self._classes[int(rng.integers(len(self._classes)))]
            colour, material = self._colours[int(rng.integers(len(self._colours)))], "plastic"
        else:
            o = self._objs[view.gt_id]
            cls, colour, material = o.cls, o.colour, o.material
        small = view.area < 600
        if CONFUSABLE.get(cls) and rng.random() < c.confuse_class + (c.small_confuse if small else 0.0):
            cls = CONFUSABLE[cls][int(rng.integers(len(CONFUSABLE[cls])))]
        noun = SYNONYMS[cls][int(rng.integers(len(SYNONYMS[cls])))] if rng.random() < c.synonym else cls
        if rng.random() < c.wrong_colour + c.far_colour * min(1.0, view.distance_m / 6.0):
            colour = self._colours[int(rng.integers(len(self._colours)))]
        mat = MATERIAL_ADJ[material]
        drop = rng.random() < c.missing_attribute + (c.cut_missing if view.cut else 0.0)
        form = int(rng.integers(3))
        if drop:
            first = f"A {colour} {noun}." if rng.random() < 0.5 else f"A {mat} {noun}."
        elif form == 0:
            first = f"A {colour} {mat} {noun}."
        elif form == 1:
            first = f"A {noun} made of {material}, {colour} in colour."
        else:
            first = f"This is a {colour} {noun} of {material}."
        tmpl = SECOND_LINES[int(rng.integers(len(SECOND_LINES)))]
        second = tmpl.format(where=WHERE[int(rng.integers(len(WHERE)))], place=self._place, noun=noun.split()[-1],
                             state=STATE[int(rng.integers(len(STATE)))])
        # the detail level changes what is said, never the draws (the same views give aligned captions)
        if self.detail == "class":
            first = f"A {noun}."
        elif self.detail == "colour":
            first = f"A {colour} {noun}."
        elif self.detail == "relations" and view.gt_id in self._neighbour:
            nb = self._neighbour[view.gt_id]
            second = f"It stands next to a {nb.colour} {MATERIAL_ADJ[nb.material]} {nb.cls}."
        return f"{first}\n{second}"

    def caption_views(self, views: list[View], rng: np.random.Generator) -> list[str]:
        return [self.caption_view(v, rng) for v in views]

    def caption_image(self, frame: Frame, rng: np.random.Generator, top: int = 3) -> str:
        """A whole-image caption (place recognition): the first lines of the `top` largest visible objects'
        view captions, with the same view-dependent errors, and where the camera is."""
        if frame.instance_id is None:
            raise UsageError("sim needs ground-truth instance masks to caption an image", param="captions")
        ids, area = np.unique(frame.instance_id[frame.instance_id > 0], return_counts=True)
        keep = [(int(a), int(i)) for i, a in zip(ids, area) if int(i) in self._objs]
        keep.sort(reverse=True)
        if not keep:
            return f"An empty view of a {self._place}."
        h, w = frame.instance_id.shape
        parts = []
        for a, i in keep[:top]:
            m = frame.instance_id == i
            rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
            cut = rows[0] == 0 or cols[0] == 0 or rows[-1] == h - 1 or cols[-1] == w - 1
            d = float(np.linalg.norm(self._objs[i].centroid - frame.world_from_cam[:3, 3]))
            parts.append(self.caption_view(View(i, a, d, bool(cut)), rng).split("\n", 1)[0])
        return f"A view of a {self._place}: " + " ".join(parts)

    def caption(self, frame: Frame, detections: list[Detection], rng: np.random.Generator) -> list[str]:
        views = []
        for d in detections:
            if not d.spurious and (d.gt_id is None or d.gt_id not in self._objs):
                raise UsageError("sim needs ground-truth instance ids (`segmenter` sim or gt)", param="captions")
            centroid = self._objs[d.gt_id].centroid if not d.spurious else frame.world_from_cam[:3, 3]
            r0, c0, r1, c1 = d.bbox
            h, w = d.mask.shape
            views.append(View(None if d.spurious else d.gt_id, d.area,
                              float(np.linalg.norm(centroid - frame.world_from_cam[:3, 3])),
                              r0 == 0 or c0 == 0 or r1 == h or c1 == w))
        return self.caption_views(views, rng)


class NoCaptioner:
    """No captions: every object's and image's caption is empty. For a real dataset mapped without a captioning
    model (none ships offline): the image-only methods run on it; `compress` refuses the caption methods."""

    name = "none"

    def caption_views(self, views: list[View], rng: np.random.Generator) -> list[str]:
        return [""] * len(views)

    def caption_image(self, frame: Frame, rng: np.random.Generator) -> str:
        return ""

    def caption(self, frame: Frame, detections: list[Detection], rng: np.random.Generator) -> list[str]:
        return [""] * len(detections)


class HFCaptioner:
    """A transformers image-to-text model by id or local path (offline)."""

    def __init__(self, model_id: str, prompt: str = DEFAULT_PROMPT, max_new_tokens: int = 40, device: str = "cpu"):
        self.device = torch_device(device)
        try:
            import torch
            from transformers import (AutoConfig, AutoImageProcessor, AutoModelForImageTextToText, AutoProcessor,
                                      AutoTokenizer, VisionEncoderDecoderModel)

            cfg = AutoConfig.from_pretrained(model_id, local_files_only=True)
            if cfg.model_type == "vision-encoder-decoder":
                self.processor = AutoImageProcessor.from_pretrained(model_id, local_files_only=True)
                self.tokenizer = AutoTokenizer.from_pretrained(model_id, local_files_only=True)
                self.model = VisionEncoderDecoderModel.from_pretrained(model_id, local_files_only=True).eval().to(self.device)
            else:
                self.processor = AutoProcessor.from_pretrained(model_id, local_files_only=True)
                self.model = AutoModelForImageTextToText.from_pretrained(model_id, local_files_only=True).eval().to(self.device)
        except (OSError, ValueError, ImportError) as e:
            raise BackendError(f"hf:{model_id}: cannot load offline ({type(e).__name__}: {str(e)[:200]})", param="captions") from None
        self.torch, self.prompt, self.max_new_tokens, self.name = torch, prompt, max_new_tokens, f"hf:{model_id}"
        self._encoder_decoder = cfg.model_type == "vision-encoder-decoder"

    def caption_views(self, views: list[View], rng: np.random.Generator) -> list[str]:
        return self.caption_crops([v.crop for v in views if v.crop is not None])

    def caption_crops(self, crops: list[np.ndarray]) -> list[str]:
        if not crops:
            return []
        from PIL import Image

        images = [Image.fromarray(c) for c in crops]
        with self.torch.inference_mode():
            if self._encoder_decoder:
                inputs = self.processor(images=images, return_tensors="pt").to(self.device)
                ids = self.model.generate(pixel_values=inputs["pixel_values"], max_new_tokens=self.max_new_tokens, do_sample=False)
                return [t.strip() for t in self.tokenizer.batch_decode(ids, skip_special_tokens=True)]
            inputs = self.processor(images=images, text=[self.prompt] * len(images), return_tensors="pt",
                                    padding=True).to(self.device)
            ids = self.model.generate(**inputs, max_new_tokens=self.max_new_tokens, do_sample=False)
            ids = ids[:, inputs["input_ids"].shape[1]:]
            return [t.strip() for t in self.processor.batch_decode(ids, skip_special_tokens=True)]

    def caption(self, frame: Frame, detections: list[Detection], rng: np.random.Generator) -> list[str]:
        return self.caption_crops([crop(frame.rgb, d.bbox) for d in detections])

    def caption_image(self, frame: Frame, rng: np.random.Generator) -> str:
        return self.caption_crops([frame.rgb])[0]


CAPTION_BACKENDS = ("sim", "none", "hf:<id or path>")


def make_caption_backend(name: str, truth: SceneTruth | None = None, prompt: str = DEFAULT_PROMPT, device: str = "cpu"):
    if name == "sim":
        return SimCaptioner(truth)
    if name == "none":
        return NoCaptioner()
    if name.startswith("hf:") and len(name) > 3:
        return HFCaptioner(name[3:], prompt, device=device)
    raise BackendError(f"unknown caption backend {name!r}; choose one of {', '.join(CAPTION_BACKENDS)}", param="captions")


def _nearest_neighbours(objects) -> dict:
    """Each ground-truth object's nearest other object (by centroid, on the floor plane)."""
    if len(objects) < 2:
        return {}
    c = np.array([o.centroid[:2] for o in objects])
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return {o.id: objects[int(np.argmin(d[i]))] for i, o in enumerate(objects)}


def unify_captions(captions: list[str]) -> str:
    """Consensus caption of an object's best views: the most frequent first line (ties: earliest), then the
    most frequent second line among the views that agree on it."""
    if not captions:
        return ""
    firsts = [c.split("\n", 1)[0] for c in captions]
    top = Counter(firsts).most_common(1)[0][0]
    agreeing = [c for c, f in zip(captions, firsts) if f == top]
    return Counter(agreeing).most_common(1)[0][0]
