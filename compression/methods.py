"""Map compression methods on one interface (DESIGN §5).

    codec = fit(method, features (N, D), text_emb (N, T) | None, dims=[...], bits=8)
    blobs = codec.encode_vectors(features, text_emb, c)        # list of N byte strings (vector part)
    vecs  = codec.decode_vectors(blobs, c)                     # (N, c) float32
    m     = codec.match_vectors(vecs, caption_emb | None)      # (N, M) unit rows: what the filter compares
    q     = codec.query(features (K, D), caption_emb | None, c) # (K, M) the robot's live observations

Methods: full (float32 reference), ssr, pca-image, ae-image (one autoencoder per size), pca-text,
pca-image+llmzip. The caption (LLMZip) is stored by methods with `uses_caption`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from ssrloc.errors import CodecError, UsageError

from .quantize import check_bits, pack, unpack, vector_bytes
from .ssr import SSRConfig, build_mlp, train_ssr

METHODS = ("full", "ssr", "pca-image", "ae-image", "pca-text", "pca-image+llmzip", "jpeg", "jp2")
IMAGE_CODECS = {"jpeg", "jp2"}  # crops stored as images; `dims` are quality levels; features re-extracted on decode
NESTED = {"full", "ssr", "pca-image", "pca-text", "pca-image+llmzip"}  # a c-prefix of the largest vector is valid
USES_CAPTION = {"ssr", "pca-image+llmzip"}
TEXT_WEIGHT = 0.5  # share of match similarity from the caption for caption methods


def _n(x: np.ndarray) -> np.ndarray:
    return (x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)).astype(np.float32)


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


def _mlp_forward(params: dict[str, np.ndarray], prefix: str, x: np.ndarray) -> np.ndarray:
    """Numpy forward of Linear-GELU-...-Linear stored as torch state_dict keys prefix{0,2,4,...}.weight/bias."""
    from scipy.special import erf

    layers = sum(1 for k in params if k.startswith(prefix) and k.endswith(".weight"))
    h = x.astype(np.float32)
    for i in range(layers):
        h = h @ params[f"{prefix}{2 * i}.weight"].T + params[f"{prefix}{2 * i}.bias"]
        if i < layers - 1:
            h = 0.5 * h * (1 + erf(h / np.sqrt(2)))
    return h.astype(np.float32)


@dataclass
class MapCodec:
    method: str
    dims: tuple[int, ...]
    bits: int
    feature_dim: int
    params: dict[str, np.ndarray] = field(repr=False)
    text_weight: float = TEXT_WEIGHT
    train_s: float = 0.0
    extractor: object = field(default=None, repr=False, compare=False)  # pixel feature backend (jpeg / jp2)

    @property
    def uses_caption(self) -> bool:
        return self.method in USES_CAPTION

    @property
    def nested(self) -> bool:
        return self.method in NESTED

    @property
    def weights_hash(self) -> str:
        h = hashlib.sha256(f"{self.method}|{self.dims}|{self.bits}|{self.feature_dim}|{self.text_weight}".encode())
        for k in sorted(self.params):
            h.update(k.encode()); h.update(np.ascontiguousarray(self.params[k]).tobytes())
        return h.hexdigest()

    def _check_c(self, c: int) -> None:
        if self.method in IMAGE_CODECS:
            if c not in self.dims:
                raise UsageError(f"--dims: {self.method} was fitted for qualities {list(self.dims)}, not {c}")
            return
        if c not in self.dims and not (self.nested and c <= max(self.dims)):
            raise UsageError(f"--dims: {self.method} was fitted for dims {list(self.dims)}, not {c}")

    def project(self, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> np.ndarray:
        """The unquantized c-dim vector part of each object: (N, c) float32."""
        self._check_c(c)
        if features.ndim != 2 or features.shape[1] != self.feature_dim:
            raise UsageError(f"features have shape {features.shape}, the {self.method} codec expects (N, {self.feature_dim})")
        p = self.params
        if self.method == "full" or self.method in IMAGE_CODECS:
            return _n(features) if self.method in IMAGE_CODECS else _n(features)[:, :c]
        if self.method == "ssr":
            return _mlp_forward(p, "g.", _n(features))[:, :c]
        if self.method in ("pca-image", "pca-image+llmzip"):
            return ((_n(features) - p["pca.mean"]) @ p["pca.components"][:c].T).astype(np.float32)
        if self.method == "pca-text":
            if text_emb is None:
                raise UsageError("pca-text needs captions")
            return ((text_emb - p["pca.mean"]) @ p["pca.components"][:c].T).astype(np.float32)
        if self.method == "ae-image":
            return _mlp_forward(p, f"ae{c}.", _n(features))
        raise UsageError(f"unknown method {self.method}")

    def _range(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        key = c if not self.nested else max(self.dims)
        return self.params[f"q.lo{key}"], self.params[f"q.hi{key}"]

    def encode_crops(self, crops: list[np.ndarray], quality: int) -> list[bytes]:
        """JPEG (quality 1..100) or JPEG 2000 (PSNR target in dB = quality) bytes of each object's best crop."""
        import imagecodecs

        self._check_c(quality)
        if self.method == "jpeg":
            return [imagecodecs.jpeg_encode(np.ascontiguousarray(c), level=int(quality)) for c in crops]
        return [imagecodecs.jpeg2k_encode(np.ascontiguousarray(c), level=float(quality), codecformat="j2k") for c in crops]

    def decode_crops(self, blobs: list[bytes]) -> np.ndarray:
        """Decode the stored images and re-extract features with the pixel backend: (N, D)."""
        import imagecodecs

        if self.extractor is None:
            raise UsageError(f"{self.method}: decoding re-extracts features; a pixel feature backend is needed")
        try:
            crops = [imagecodecs.jpeg_decode(b) if self.method == "jpeg" else imagecodecs.jpeg2k_decode(b) for b in blobs]
        except Exception as e:  # imagecodecs raises its own error classes
            raise CodecError(f"{self.method}: corrupt image ({e})") from None
        return self.extractor.embed_crops(crops)

    def encode_vectors(self, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> list[bytes]:
        lo, hi = self._range(c)
        return [pack(v, lo, hi, self.bits) for v in self.project(features, text_emb, c)]

    def decode_vectors(self, blobs: list[bytes], c: int) -> np.ndarray:
        if self.method in IMAGE_CODECS:
            return self.decode_crops(blobs)
        lo, hi = self._range(c)
        return np.stack([unpack(b, c, lo, hi, self.bits) for b in blobs]).astype(np.float32) if blobs \
            else np.zeros((0, c), np.float32)

    def vector_bytes(self, c: int) -> int:
        """Bytes of one stored vector (image codecs: variable, see the container's records)."""
        return 0 if self.method in IMAGE_CODECS else vector_bytes(c, self.bits)

    def match_vectors(self, vecs: np.ndarray, caption_emb: np.ndarray | None) -> np.ndarray:
        """(N, c) vector parts (+ caption embeddings) -> (N, M) unit match vectors."""
        if not self.uses_caption:
            return _n(vecs)
        if caption_emb is None:
            raise UsageError(f"{self.method} matches on captions: pass their embeddings")
        return np.concatenate([np.sqrt(1 - self.text_weight) * _n(vecs), np.sqrt(self.text_weight) * _n(caption_emb)], 1)

    def query(self, features: np.ndarray, caption_emb: np.ndarray | None, c: int) -> np.ndarray:
        """Live observations (K, D) (+ their captions' embeddings) -> (K, M) match vectors."""
        return self.match_vectors(self.project(features, caption_emb, c), caption_emb)


def fit(method: str, features: np.ndarray, text_emb: np.ndarray | None, dims, bits: int = 32,
        ssr_cfg: SSRConfig | None = None, seed: int = 0, progress=None) -> MapCodec:
    """Fit `method` once on a map's features (N, D) and caption embeddings (N, T) for all `dims`."""
    import time

    if method not in METHODS:
        raise UsageError(f"--method: unknown method {method!r}; choose one of {', '.join(METHODS)}")
    check_bits(bits)
    dims = tuple(sorted({int(c) for c in dims}))
    if not dims or dims[0] < 1:
        raise UsageError(f"--dims: need positive sizes, got {list(dims)}")
    features = _n(np.asarray(features, np.float32))
    n, d = features.shape
    if method == "full":  # the float32 reference: every dimension, no quantization
        dims, bits = (d,), 32
    if method in ("pca-text", "ssr", "pca-image+llmzip") and text_emb is None:
        raise UsageError(f"{method} needs caption embeddings")
    t0 = time.perf_counter()
    params: dict[str, np.ndarray] = {}
    cmax = max(dims)
    if method == "ssr":
        cfg = ssr_cfg or SSRConfig(dims=dims, seed=seed)
        if tuple(cfg.dims) != dims:
            from dataclasses import replace

            cfg = replace(cfg, dims=dims)
        state, _ = train_ssr(features, text_emb, cfg, progress)
        params.update({f"g.{k}": v.numpy() for k, v in state.items()})
    elif method in ("pca-image", "pca-image+llmzip"):
        params["pca.mean"], params["pca.components"] = _pca(features, cmax)
    elif method == "pca-text":
        params["pca.mean"], params["pca.components"] = _pca(np.asarray(text_emb, np.float32), cmax)
    elif method == "ae-image":
        for i, c in enumerate(dims):
            params.update(_train_ae(features, c, seed + i))
    codec = MapCodec(method, dims, bits, d, params)
    if method in IMAGE_CODECS:
        codec.train_s = time.perf_counter() - t0
        return codec
    # quantization ranges from the map's own vectors (1 % margin)
    for c in (dims if not codec.nested else (cmax,)):
        v = codec.project(features, text_emb, c)
        lo, hi = v.min(0), v.max(0)
        pad = 0.01 * np.maximum(hi - lo, 1e-6)
        params[f"q.lo{c}"], params[f"q.hi{c}"] = (lo - pad).astype(np.float32), (hi + pad).astype(np.float32)
    codec.train_s = time.perf_counter() - t0
    return codec
