"""Map compression methods, one small class each, on one codec interface (DESIGN §5).

    codec = fit("ssr", features (N, D), text_emb (N, T) | None, dims=[...], bits=8)
    blobs = codec.encode_vectors(features, text_emb, c)        # N byte strings (the stored vector part)
    vecs  = codec.decode_vectors(blobs, c)                     # (N, c) float32
    m     = codec.match_vectors(vecs, caption_emb | None)      # (N, M) unit rows: what the filter compares
    q     = codec.query(features (K, D), caption_emb | None, c) # (K, M): the robot's live observations

Every method declares what it is:
    nested        a c-prefix of its largest stored vector is a valid c-dims vector (one model, every size)
    uses_caption  stores each object's caption (LLMZip) and matches on its text embedding too
    needs_text    needs caption embeddings to fit or to project
    image         stores the object's best crop as an image; sizes are quality levels, not dims; features
                  are re-extracted from the decoded pixels (the image-compression baseline)
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from ssrloc.core.errors import CodecError, UsageError
from ssrloc.core.geometry import unit_rows

from .quantize import check_bits, pack, unpack, vector_bytes
from .ssr import SSRConfig, mlp_forward, image_text_weights, train_ssr

TEXT_WEIGHT = 0.5  # share of the match similarity that comes from the caption, for caption methods


def _pca(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and the top-k principal directions (k, D); zero rows past the data's rank."""
    mean = x.mean(0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    comps = np.zeros((k, x.shape[1]))
    r = min(k, len(vt))
    comps[:r] = vt[:r]
    # deterministic sign: the largest-magnitude coefficient of each component is positive
    signs = np.sign(comps[np.arange(k), np.abs(comps).argmax(1)])
    comps *= np.where(signs == 0, 1, signs)[:, None]
    return mean.astype(np.float32), comps.astype(np.float32)


def _train_ae(x: np.ndarray, c: int, seed: int, epochs: int = 400) -> dict[str, np.ndarray]:
    """A denoising autoencoder D -> 256 -> c -> 256 -> D; returns the encoder's weights."""
    import torch

    g = torch.Generator().manual_seed(seed)
    d = x.shape[1]
    with torch.random.fork_rng():  # seeded layer init without touching the caller's global generator
        torch.manual_seed(seed)
        enc = torch.nn.Sequential(torch.nn.Linear(d, 256), torch.nn.GELU(), torch.nn.Linear(256, c))
        dec = torch.nn.Sequential(torch.nn.Linear(c, 256), torch.nn.GELU(), torch.nn.Linear(256, d))
    opt = torch.optim.Adam(list(enc.parameters()) + list(dec.parameters()), lr=2e-3)
    xt = torch.from_numpy(np.ascontiguousarray(x, np.float32))
    for _ in range(epochs):
        perm = torch.randperm(len(xt), generator=g)
        for s in range(0, len(xt), 256):
            b = xt[perm[s:s + 256]]
            noisy = b + 0.3 * b.norm(dim=-1, keepdim=True) * torch.randn(b.shape, generator=g) / np.sqrt(d)
            loss = ((dec(enc(noisy)) - b) ** 2).sum(-1).mean()
            opt.zero_grad(); loss.backward(); opt.step()
    return {f"ae{c}.{k}": v.detach().numpy().copy() for k, v in enc.state_dict().items()}


class Method:
    """A compression method: how it is fitted and how a feature becomes its stored c-vector."""

    name: ClassVar[str]
    nested: ClassVar[bool] = False
    uses_caption: ClassVar[bool] = False
    needs_text: ClassVar[bool] = False
    image: ClassVar[bool] = False

    def fit_params(self, features: np.ndarray, text_emb: np.ndarray | None, dims: tuple[int, ...], seed: int,
                   ssr_cfg: SSRConfig | None, progress) -> dict[str, np.ndarray]:
        return {}

    def project(self, params: dict, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> np.ndarray:
        """Unit features (N, D) (+ caption embeddings) -> the unquantized stored vectors (N, c) float32."""
        raise NotImplementedError


class Full(Method):
    """The float32 reference: every dimension of the feature, unquantized."""

    name = "full"

    def project(self, params, features, text_emb, c):
        return features[:, :c]


class SSR(Method):
    """Similarity Space Replication: a Matryoshka MLP trained to replicate the feature similarities (§3.3)."""

    name = "ssr"
    nested = uses_caption = needs_text = True

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress):
        cfg = replace(ssr_cfg or SSRConfig(), dims=dims, seed=seed)
        state, _ = train_ssr(features, text_emb, cfg, progress)
        return {f"g.{k}": v.numpy() for k, v in state.items()}

    def project(self, params, features, text_emb, c):
        return mlp_forward(params, "g.", features)[:, :c]


class PCAImage(Method):
    name = "pca-image"
    nested = True

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress):
        mean, comps = _pca(features, max(dims))
        return {"pca.mean": mean, "pca.components": comps}

    def project(self, params, features, text_emb, c):
        return ((features - params["pca.mean"]) @ params["pca.components"][:c].T).astype(np.float32)


class PCAImageLLMZip(PCAImage):
    """The text-aided baseline: PCA of the image feature beside the same LLMZip caption SSR stores."""

    name = "pca-image+llmzip"
    uses_caption = needs_text = True


class PCAText(Method):
    """PCA of the caption's text embedding alone (no image part)."""

    name = "pca-text"
    nested = needs_text = True

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress):
        mean, comps = _pca(np.asarray(text_emb, np.float32), max(dims))
        return {"pca.mean": mean, "pca.components": comps}

    def project(self, params, features, text_emb, c):
        if text_emb is None:
            raise UsageError("pca-text needs caption embeddings")
        return ((text_emb - params["pca.mean"]) @ params["pca.components"][:c].T).astype(np.float32)


class AEImage(Method):
    """A denoising autoencoder per size, as in the paper (not nested)."""

    name = "ae-image"

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress):
        params: dict[str, np.ndarray] = {}
        for i, c in enumerate(dims):
            params.update(_train_ae(features, c, seed + i))
            if progress:
                progress(i + 1, len(dims))
        return params

    def project(self, params, features, text_emb, c):
        return mlp_forward(params, f"ae{c}.", features)


class ImageCrop(Method):
    """Stores each object's best crop as an image; the decoder re-extracts features from the pixels."""

    image = True
    quality_help: ClassVar[str] = ""

    def encode_image(self, crop: np.ndarray, quality: int) -> bytes:
        raise NotImplementedError

    def decode_image(self, data: bytes) -> np.ndarray:
        raise NotImplementedError


class JPEG(ImageCrop):
    name = "jpeg"
    quality_help = "JPEG quality 1..100"

    def encode_image(self, crop, quality):
        import imagecodecs

        return imagecodecs.jpeg_encode(np.ascontiguousarray(crop), level=int(quality))

    def decode_image(self, data):
        import imagecodecs

        return imagecodecs.jpeg_decode(data)


class JPEG2000(ImageCrop):
    name = "jp2"
    quality_help = "JPEG 2000 target PSNR in dB"

    def encode_image(self, crop, quality):
        import imagecodecs

        return imagecodecs.jpeg2k_encode(np.ascontiguousarray(crop), level=float(quality), codecformat="j2k")

    def decode_image(self, data):
        import imagecodecs

        return imagecodecs.jpeg2k_decode(data)


METHODS: dict[str, Method] = {m.name: m for m in (Full(), SSR(), PCAImage(), AEImage(), PCAText(), PCAImageLLMZip(),
                                                  JPEG(), JPEG2000())}
VECTOR_METHODS = tuple(n for n, m in METHODS.items() if not m.image)
IMAGE_METHODS = tuple(n for n, m in METHODS.items() if m.image)


def get_method(name: str, what: str = "--method") -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise UsageError(f"{what}: unknown method {name!r}; choose one of {', '.join(METHODS)}") from None


def combine_image_text(img: np.ndarray, text_emb: np.ndarray, text_weight: float) -> np.ndarray:
    """Match vector [a·n(v) ⊕ b·n(t)] with (a, b) from `image_text_weights`: (N, c) + (N, T) -> (N, c + T)."""
    a, b = image_text_weights(text_weight)
    return np.concatenate([a * unit_rows(img), b * unit_rows(text_emb)], 1).astype(np.float32)


@dataclass
class MapCodec:
    """A fitted method: its parameters, sizes and quantization, and the text weight it was trained with."""

    method: Method
    dims: tuple[int, ...]  # vector sizes (image methods: quality levels)
    bits: int
    feature_dim: int
    params: dict[str, np.ndarray] = field(repr=False)
    text_weight: float = TEXT_WEIGHT
    train_s: float = 0.0

    @property
    def name(self) -> str:
        return self.method.name

    @property
    def weights_hash(self) -> str:
        h = hashlib.sha256(f"{self.name}|{self.dims}|{self.bits}|{self.feature_dim}|{self.text_weight}".encode())
        for k in sorted(self.params):
            h.update(k.encode()); h.update(np.ascontiguousarray(self.params[k]).tobytes())
        return h.hexdigest()

    def check_size(self, c: int, what: str = "--dims") -> None:
        if self.method.image:
            if c not in self.dims:
                raise UsageError(f"--quality: {self.name} was fitted for qualities {list(self.dims)}, not {c}")
        elif c not in self.dims and not (self.method.nested and 1 <= c <= max(self.dims)):
            raise UsageError(f"{what}: {self.name} was fitted for dims {list(self.dims)}, not {c}")

    def project(self, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> np.ndarray:
        """The unquantized c-dim vector part of each object: (N, c) float32."""
        if self.method.image:
            raise UsageError(f"{self.name} stores images, not vectors")
        self.check_size(c)
        if features.ndim != 2 or features.shape[1] != self.feature_dim:
            raise UsageError(f"features have shape {features.shape}, the {self.name} codec expects (N, {self.feature_dim})")
        return self.method.project(self.params, unit_rows(features), text_emb, c)

    def _range(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        key = max(self.dims) if self.method.nested else c
        return self.params[f"q.lo{key}"], self.params[f"q.hi{key}"]

    def vector_bytes(self, c: int) -> int:
        """Bytes of one stored vector of c dims (vector methods only)."""
        return vector_bytes(c, self.bits)

    def encode_vectors(self, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> list[bytes]:
        lo, hi = self._range(c)
        return [pack(v, lo, hi, self.bits) for v in self.project(features, text_emb, c)]

    def decode_vectors(self, blobs: list[bytes], c: int) -> np.ndarray:
        """Stored vector parts -> (N, c) float32 (vector methods only)."""
        if self.method.image:
            raise UsageError(f"{self.name} stores images: use decode_images and re-extract features")
        lo, hi = self._range(c)
        return np.stack([unpack(b, c, lo, hi, self.bits) for b in blobs]).astype(np.float32) if blobs \
            else np.zeros((0, c), np.float32)

    def encode_images(self, crops: list[np.ndarray], quality: int) -> list[bytes]:
        self.check_size(quality)
        return [self.method.encode_image(c, quality) for c in crops]

    def decode_images(self, blobs: list[bytes]) -> list[np.ndarray]:
        try:
            return [self.method.decode_image(b) for b in blobs]
        except Exception as e:  # imagecodecs raises its own error classes
            raise CodecError(f"{self.name}: corrupt image ({type(e).__name__}: {e})") from None

    def match_vectors(self, vecs: np.ndarray, caption_emb: np.ndarray | None) -> np.ndarray:
        """(N, c) vector parts (+ caption embeddings) -> (N, M) unit match vectors."""
        if not self.method.uses_caption:
            return unit_rows(vecs)
        if caption_emb is None:
            raise UsageError(f"{self.name} matches on captions: pass their embeddings")
        return combine_image_text(vecs, caption_emb, self.text_weight)

    def query(self, features: np.ndarray, caption_emb: np.ndarray | None, c: int) -> np.ndarray:
        """Live observations (K, D) (+ their captions' embeddings) -> (K, M) match vectors."""
        if self.method.image:  # the robot compares its own full feature with the re-extracted one
            return unit_rows(features)
        return self.match_vectors(self.project(features, caption_emb, c), caption_emb)


def check_fit_args(method: str, features: np.ndarray, text_emb: np.ndarray | None, dims, bits: int):
    """Validate a fit request -> (method, unit features, sorted dims, bits)."""
    m = get_method(method)
    check_bits(bits)
    dims = tuple(sorted({int(c) for c in dims}))
    if not dims or dims[0] < 1:
        raise UsageError(f"--dims: need positive sizes, got {list(dims)}")
    features = unit_rows(np.asarray(features, np.float32))
    if features.ndim != 2 or len(features) == 0:
        raise UsageError(f"{method}: nothing to fit (features of shape {features.shape})")
    d = features.shape[1]
    if m.name == "full":  # the float32 reference: every dimension, no quantization
        dims, bits = (d,), 32
    elif not m.image and max(dims) > d and m.name != "pca-text":
        raise UsageError(f"--dims: {max(dims)} is more than the feature dimension {d}")
    if m.needs_text and text_emb is None:
        raise UsageError(f"{method} needs caption embeddings")
    if m.name == "pca-text" and max(dims) > text_emb.shape[1]:
        raise UsageError(f"--dims: {max(dims)} is more than the text embedding dimension {text_emb.shape[1]}")
    return m, features, dims, bits


def vector_ranges(m: Method, params: dict, features: np.ndarray, text_emb: np.ndarray | None,
                  dims: tuple[int, ...]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per stored size key: the (min, max) of the projected vectors of these objects (one key for a nested
    method). Federated training reduces these over the nodes before `set_ranges`."""
    out = {}
    for c in ((max(dims),) if m.nested else dims):
        v = m.project(params, features, text_emb, c)
        out[c] = (v.min(0), v.max(0))
    return out


def set_ranges(name: str, params: dict, ranges: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
    """Quantization ranges q.lo{c}, q.hi{c} from the vectors' (min, max) with a 1 % margin."""
    for c, (lo, hi) in ranges.items():
        pad = 0.01 * np.maximum(hi - lo, 1e-6)
        params[f"q.lo{c}"], params[f"q.hi{c}"] = (lo - pad).astype(np.float32), (hi + pad).astype(np.float32)
        if not (np.all(np.isfinite(params[f"q.lo{c}"])) and np.all(np.isfinite(params[f"q.hi{c}"]))):
            raise CodecError(f"{name}: non-finite vectors after fitting (diverged training?)")


def fit(method: str, features: np.ndarray, text_emb: np.ndarray | None, dims, bits: int = 32,
        ssr_cfg: SSRConfig | None = None, seed: int | None = None, progress=None) -> MapCodec:
    """Fit `method` once on features (N, D) and caption embeddings (N, T) for all `dims` (image methods:
    quality levels). `seed` overrides `ssr_cfg.seed` when given."""
    m, features, dims, bits = check_fit_args(method, features, text_emb, dims, bits)
    cfg = ssr_cfg or SSRConfig()
    seed = cfg.seed if seed is None else int(seed)
    t0 = time.perf_counter()
    params = m.fit_params(features, text_emb, dims, seed, cfg, progress)
    codec = MapCodec(m, dims, bits, features.shape[1], params, cfg.text_weight if m.name == "ssr" else TEXT_WEIGHT)
    if not m.image:  # quantization ranges from the map's own vectors; one range for a nested method
        set_ranges(method, params, vector_ranges(m, params, features, text_emb, dims))
    codec.train_s = time.perf_counter() - t0
    return codec
