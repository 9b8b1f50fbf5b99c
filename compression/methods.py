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
from importlib.metadata import entry_points
from dataclasses import asdict, dataclass, field, replace
from typing import ClassVar

import numpy as np

from ssrloc.core.errors import CodecError, UsageError
from ssrloc.core.geometry import unit_rows

from .pca import pca as _pca
from .quantize import check_bits, from_levels, pack, pack_levels, to_levels, unpack, unpack_levels, vector_bytes
from .vectorcode import DEFAULT_CODE, VECTOR_CODES, arith_decode, arith_encode, entropy_coded, fit_prior, level_histogram
from .ssr import SSRConfig, mlp_forward, image_text_weights, train_ssr
from . import hyperprior as _hp
from . import ssr2 as _ssr2

TEXT_WEIGHT = 0.5  # share of the match similarity that comes from the caption, for caption methods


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
    """A compression method: how it is fitted and how a feature becomes its stored c-vector. The one owner of
    every rule about the method (DESIGN §9, STYLE §15): which sizes it fits and how they group into fitted
    codecs, its dims limit, its bit policy, the parameter tensors a container must carry, what it needs to fit
    and the training settings it records. Code elsewhere asks the method; it never compares its name."""

    name: ClassVar[str]
    nested: ClassVar[bool] = False
    uses_caption: ClassVar[bool] = False
    needs_text: ClassVar[bool] = False
    image: ClassVar[bool] = False
    reference: ClassVar[bool] = False  # the uncompressed map every result is compared with
    federated: ClassVar[bool] = False  # can be trained by SSR-FL nodes (compression/federated.py)
    uses_views: ClassVar[bool] = False  # trains on the map's single views (mapping.MapViews) where it has them
    prefix_projection: ClassVar[bool] = False  # every size is a prefix of one computation (full_projection)
    # the filter's association temperature as a multiple of the map's similarity spread (MCLConfig.tau_spread) that
    # this method's similarities want, where it differs from the rule's (chosen on validation scenes); a kind's
    # filter takes it where its profile says so (MCLConfig.codec_tau_spread)
    association_spread: ClassVar[float | None] = None
    kind_offsets: ClassVar[bool] = False  # fit_kinds: one projection across scene kinds, an offset per kind
    fixed_bits: ClassVar[int | None] = None  # stores at this bit depth whatever is asked
    # the training settings it takes: the kind profile's section it trains from ("ssr": SSRConfig, "ssr2":
    # SSR2Config; None: nothing it trains is set from outside) and the command-line flags that write into that
    # section (flag -> config fields). A flag no method of a run takes is a usage error (cli.main.run_settings).
    train_section: ClassVar[str | None] = None
    train_flags: ClassVar[dict[str, tuple[str, ...]]] = {}
    default_qualities: ClassVar[tuple[int, ...]] = ()  # image methods: the quality levels a sweep uses
    quality_help: ClassVar[str] = ""

    @property
    def shareable(self) -> bool:
        """Has trained parameters a fleet can share as a `.ssrc` codec."""
        return not self.image and not self.reference

    @property
    def budgetable(self) -> bool:
        """A byte budget can choose each object's size among its prefixes (compression/budget.py)."""
        return self.nested and not self.image

    # ---------------------------------------------------------------- sizes
    def max_dims(self, feature_dim: int, text_dim: int | None = None) -> int | None:
        """The largest size it can store (None: sizes are quality levels, not dims)."""
        return None if self.image else feature_dim

    def fit_sizes(self, dims, feature_dim: int, text_dim: int | None = None) -> tuple[int, ...]:
        """The sizes one fit covers, checked: sorted, positive, within `max_dims`. UsageError names `dims`."""
        dims = tuple(sorted({int(c) for c in dims}))
        if not dims or dims[0] < 1:
            raise UsageError(f"need positive sizes, got {list(dims)}", param="dims")
        limit = self.max_dims(feature_dim, text_dim)
        if limit is not None and dims[-1] > limit:
            raise UsageError(f"{dims[-1]} is more than {self.name}'s limit of {limit} (the "
                             f"{'text embedding' if self.needs_text and not self.uses_caption else 'feature'} "
                             "dimension)", param="dims")
        return dims

    def size_groups(self, sizes: tuple[int, ...]) -> list[tuple[int, ...]]:
        """Sizes that share one fitted codec: all of them for a nested method, one each otherwise."""
        return [tuple(sizes)] if self.nested else [(c,) for c in sizes]

    def sweep(self, dims, feature_dim: int, text_dim: int | None = None,
              qualities: dict[str, list[int]] | None = None) -> list[tuple[int, ...]]:
        """The groups of sizes a sweep over `dims` fits (sizes past the limit dropped; image methods sweep
        their quality levels, `qualities[name]` or the defaults)."""
        if self.image:
            return self.size_groups(tuple((qualities or {}).get(self.name) or self.default_qualities))
        limit = self.max_dims(feature_dim, text_dim)
        sizes = tuple(sorted({int(c) for c in dims if limit is None or int(c) <= limit}))
        return self.size_groups(sizes) if sizes else []

    def bits_for(self, bits: int) -> int:
        return self.fixed_bits or bits

    def range_keys(self, dims: tuple[int, ...]) -> tuple[int, ...]:
        """Sizes whose quantization range is stored: one range for a nested method (prefixes share it)."""
        return (max(dims),) if self.nested else tuple(dims)

    # ---------------------------------------------------------------- parameters
    def param_shapes(self, dims: tuple[int, ...], feature_dim: int) -> dict[str, tuple[int, ...] | None]:
        """The parameter tensors a fitted codec carries (shape, or None where only the name is known)."""
        if self.image:
            return {}
        return {f"q.{b}{c}": (c,) for c in self.range_keys(dims) for b in ("lo", "hi")}

    def check_params(self, params: dict[str, np.ndarray], dims: tuple[int, ...], feature_dim: int) -> str | None:
        """What is wrong with a codec's parameters (names, shapes, finite values, ordered ranges), or None."""
        for key, shape in self.param_shapes(dims, feature_dim).items():
            if key not in params:
                return f"lack {key!r} for {self.name}"
            if shape is not None and tuple(params[key].shape) != shape:
                return f"{key!r} has shape {tuple(params[key].shape)}, expected {shape}"
        for key, v in params.items():
            if v.dtype.kind != "f" or not np.all(np.isfinite(v)):
                return f"{key!r} is not finite floating point"
            if v.size and np.abs(v).max() > MAX_PARAM_ABS:
                return f"{key!r} holds values beyond ±{MAX_PARAM_ABS:g} (forged or diverged)"
        for c in self.range_keys(dims) if not self.image else ():
            lo, hi = params[f"q.lo{c}"], params[f"q.hi{c}"]
            if not np.all(hi > lo) or np.abs(np.concatenate([lo, hi])).max(initial=0) > MAX_VECTOR_ABS:
                return f"quantization range q.lo{c}/q.hi{c} is empty, inverted or beyond ±{MAX_VECTOR_ABS:g}"
        return None

    # ---------------------------------------------------------------- fitting
    def text_weight(self, cfg: SSRConfig) -> float:
        """Share of the match similarity that comes from the caption (caption methods)."""
        return TEXT_WEIGHT

    def hyperparameters(self, cfg: SSRConfig) -> dict:
        """What a codec file records about how the method was trained."""
        return {}

    def fit_params(self, features: np.ndarray, text_emb: np.ndarray | None, dims: tuple[int, ...], seed: int,
                   ssr_cfg: SSRConfig, progress, views=None, ssr2_cfg=None) -> dict[str, np.ndarray]:
        return {}

    def text_weight_for(self, params: dict, dims: tuple[int, ...], c: int, text_weight: float) -> float:
        """Share of the match similarity from the caption at size c (the codec's one weight unless learned per size)."""
        return text_weight

    def project(self, params: dict, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> np.ndarray:
        """Unit features (N, D) (+ caption embeddings) -> the unquantized stored vectors (N, c) float32."""
        raise NotImplementedError

    def full_projection(self, params: dict, features: np.ndarray, text_emb: np.ndarray | None) -> np.ndarray:
        """The one computation whose first c columns are `project` at every size c (prefix_projection methods: their
        sizes then cost one projection, not one each)."""
        raise NotImplementedError


MAX_VECTOR_ABS = 1e4  # projections of unit features stay far inside this; a range beyond it is forged or diverged
MAX_PARAM_ABS = 1e6  # no trained weight of these small models comes near it


def _check_pca(params: dict[str, np.ndarray], slack: float = 1e-3) -> str | None:
    """A PCA of unit rows: the mean inside the unit ball, components of norm 1 (or 0 past the data's rank)."""
    mean, comps = params["pca.mean"], params["pca.components"]
    if np.linalg.norm(mean) > 1 + slack:
        return "'pca.mean' lies outside the unit ball (the mean of unit features cannot)"
    norms = np.linalg.norm(comps, axis=1)
    if not np.all((norms < slack) | (np.abs(norms - 1) < slack)):
        return "'pca.components' rows are not unit (or zero) vectors"
    return None


def _check_mlp(params: dict[str, np.ndarray], prefix: str, d_in: int, need: int) -> str | None:
    """A Linear-GELU-...-Linear stored as prefix{0,2,...}.weight/bias: layers present, shapes chained from d_in,
    at least `need` outputs."""
    layers = sorted(int(k[len(prefix):].split(".")[0]) for k in params if k.startswith(prefix) and k.endswith(".weight"))
    if not layers or layers != list(range(0, 2 * len(layers), 2)):
        return f"lack the {prefix}* network layers"
    for i in layers:
        w, b = params[f"{prefix}{i}.weight"], params.get(f"{prefix}{i}.bias")
        if w.ndim != 2 or w.shape[1] != d_in or b is None or b.shape != (w.shape[0],):
            return f"{prefix}{i}.weight/bias has the wrong shape"
        d_in = w.shape[0]
    if d_in < need:
        return f"{prefix}* outputs {d_in} dims, {need} are needed"
    return None


class Full(Method):
    """The float32 reference: every dimension of the feature, unquantized, whatever size is asked."""

    name = "full"
    reference = True
    fixed_bits = 32

    def fit_sizes(self, dims, feature_dim, text_dim=None):
        return (int(feature_dim),)

    def sweep(self, dims, feature_dim, text_dim=None, qualities=None):
        return [(int(feature_dim),)]

    def project(self, params, features, text_emb, c):
        return features[:, :c]


class SSR(Method):
    """Similarity Space Replication: a Matryoshka MLP trained to replicate the feature similarities (§3.3)."""

    name = "ssr"
    nested = uses_caption = needs_text = federated = prefix_projection = True
    train_section = "ssr"
    train_flags = {"tau": ("tau_teacher", "tau_student"), "text_weight": ("text_weight",), "kl": ("kl",),
                   "epochs": ("epochs",), "noise": ("noise",)}

    def text_weight(self, cfg):
        return cfg.text_weight

    def hyperparameters(self, cfg):
        return cfg.hyperparameters()

    def check_params(self, params, dims, feature_dim):
        return super().check_params(params, dims, feature_dim) or _check_mlp(params, "g.", feature_dim, max(dims))

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress, views=None, ssr2_cfg=None):
        state, _ = train_ssr(features, text_emb, dims, ssr_cfg, seed, progress)
        return {f"g.{k}": v.numpy() for k, v in state.items()}

    def project(self, params, features, text_emb, c):
        return self.full_projection(params, features, text_emb)[:, :c]

    def full_projection(self, params, features, text_emb):
        return mlp_forward(params, "g.", features)


class PCAImage(Method):
    name = "pca-image"
    nested = True

    def param_shapes(self, dims, feature_dim):
        return {**super().param_shapes(dims, feature_dim), "pca.mean": (feature_dim,),
                "pca.components": (max(dims), feature_dim)}

    def check_params(self, params, dims, feature_dim):
        return super().check_params(params, dims, feature_dim) or _check_pca(params)

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress, views=None, ssr2_cfg=None):
        mean, comps = _pca(features, max(dims))
        return {"pca.mean": mean, "pca.components": comps}

    def project(self, params, features, text_emb, c):
        return ((features - params["pca.mean"]) @ params["pca.components"][:c].T).astype(np.float32)


class PCAImageLLMZip(PCAImage):
    """The text-aided baseline: PCA of the image feature beside the same LLMZip caption SSR stores."""

    name = "pca-image+llmzip"
    uses_caption = needs_text = True


class PCAText(Method):
    """PCA of the caption's text embedding alone (no image part): its sizes are limited by the text embedding."""

    name = "pca-text"
    nested = needs_text = True

    def max_dims(self, feature_dim, text_dim=None):
        return text_dim

    def param_shapes(self, dims, feature_dim):
        return {**super().param_shapes(dims, feature_dim), "pca.mean": None, "pca.components": None}

    def check_params(self, params, dims, feature_dim):
        bad = super().check_params(params, dims, feature_dim)
        if bad:
            return bad
        mean, comps = params["pca.mean"], params["pca.components"]
        if mean.ndim != 1 or comps.shape != (max(dims), len(mean)):
            return f"'pca.components' has shape {comps.shape}, expected ({max(dims)}, {len(mean)})"
        return _check_pca(params)

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress, views=None, ssr2_cfg=None):
        mean, comps = _pca(np.asarray(text_emb, np.float32), max(dims))
        return {"pca.mean": mean, "pca.components": comps}

    def project(self, params, features, text_emb, c):
        if text_emb is None:
            raise UsageError("pca-text needs caption embeddings", param="text_emb")
        return ((text_emb - params["pca.mean"]) @ params["pca.components"][:c].T).astype(np.float32)


class AEImage(Method):
    """A denoising autoencoder per size, as in the paper (not nested)."""

    name = "ae-image"

    def check_params(self, params, dims, feature_dim):
        bad = super().check_params(params, dims, feature_dim)
        for c in dims:
            bad = bad or _check_mlp(params, f"ae{c}.", feature_dim, c)
        return bad

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress, views=None, ssr2_cfg=None):
        params: dict[str, np.ndarray] = {}
        for i, c in enumerate(dims):
            params.update(_train_ae(features, c, seed + i))
            if progress:
                progress(i + 1, len(dims))
        return params

    def project(self, params, features, text_emb, c):
        return mlp_forward(params, f"ae{c}.", features)


class ImageCrop(Method):
    """Stores each object's best crop as an image; the decoder re-extracts features from the pixels. Sizes are
    quality levels, one per container."""

    image = True
    nested = False

    def fit_sizes(self, dims, feature_dim, text_dim=None):
        dims = tuple(sorted({int(c) for c in dims}))
        if not dims or dims[0] < 1:
            raise UsageError(f"need positive quality levels, got {list(dims)}", param="quality")
        return dims

    def encode_image(self, crop: np.ndarray, quality: int, params: dict) -> bytes:
        raise NotImplementedError

    def decode_image(self, data: bytes, params: dict) -> np.ndarray:
        raise NotImplementedError


class JPEG(ImageCrop):
    name = "jpeg"
    quality_help = "JPEG quality 1..100"
    default_qualities = (5, 15, 40, 80)

    def encode_image(self, crop, quality, params):
        import imagecodecs

        return imagecodecs.jpeg_encode(np.ascontiguousarray(crop), level=int(quality))

    def decode_image(self, data, params):
        import imagecodecs

        return imagecodecs.jpeg_decode(data)


class JPEG2000(ImageCrop):
    name = "jp2"
    quality_help = "JPEG 2000 target PSNR in dB"
    default_qualities = (22, 26, 30, 36)

    def encode_image(self, crop, quality, params):
        import imagecodecs

        return imagecodecs.jpeg2k_encode(np.ascontiguousarray(crop), level=float(quality), codecformat="j2k")

    def decode_image(self, data, params):
        import imagecodecs

        return imagecodecs.jpeg2k_decode(data)


class Hyperprior(ImageCrop):
    """A learned image codec (compression/hyperprior.py: Ballé et al.'s scale hyperprior, trained here on
    rendered frames, one model for every quality level). The model is shared like the LM: trained once per
    configuration and cached; the codec's parameters hold its identity (`hp.identity`), which decoding checks."""

    name = "hyperprior"
    quality_help = "learned-codec quality level 1..6"
    default_qualities = (1, 2, 4, 6)
    config = _hp.HyperpriorConfig()

    def fit_sizes(self, dims, feature_dim, text_dim=None):
        dims = super().fit_sizes(dims, feature_dim, text_dim)
        if dims[-1] > max(self.config.qualities):
            raise UsageError(f"hyperprior quality levels are {list(self.config.qualities)}, not {dims[-1]}",
                             param="quality")
        return dims

    def param_shapes(self, dims, feature_dim):
        return {"hp.identity": (_hp.ID_WORDS,)}

    def check_params(self, params, dims, feature_dim):
        bad = super().check_params(params, dims, feature_dim)
        words = params.get("hp.identity")
        if not bad and (np.any(words != np.round(words)) or np.any(words < 0) or np.any(words > 0xFFFF)):
            return "'hp.identity' is not a model identity (16-bit words)"
        return bad

    def hyperparameters(self, cfg):
        return {"model_key": self.config.key, **{k: list(v) if isinstance(v, tuple) else v
                                                 for k, v in asdict(self.config).items()}}

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress, views=None, ssr2_cfg=None):
        return {"hp.identity": _hp.identity_words(_hp.model_for(self.config, progress).identity)}

    def _model(self, params) -> _hp.HyperpriorCodec:
        want = _hp.words_identity(params["hp.identity"])
        found = _hp.find_codec(want) or _hp.model_for(self.config)
        if not found.identity.startswith(want):
            raise CodecError(f"hyperprior: the stored crops need model {want[:16]}; this machine's model (config "
                             f"{self.config.key}) is {found.identity[:16]} (trained elsewhere, or another config)")
        return found

    def encode_image(self, crop, quality, params):
        return self._model(params).encode(crop, quality)

    def decode_image(self, data, params):
        return self._model(params).decode(data)


class SSR2(Method):
    """Beyond the paper (compression/ssr2.py): a linear G from the PCA start, trained on the map's single views
    against their objects; the caption's share of the match is stored per size (learnable, 0.5 by default)."""

    name = "ssr2"
    nested = uses_caption = needs_text = uses_views = federated = True
    train_section = "ssr2"
    train_flags = {"tau": ("tau",), "epochs": ("epochs",), "noise": ("noise",)}
    # Applies only where a kind's filter sets codec_tau_spread, which no built-in profile does (profile.py: at the
    # rooms' τ 0.5 the rule's 0.6 won on validation rooms 200-203). Measured when ssr2 trained at τ 0.1:
    # its view -> object training sharpens the top match against the spread the τ rule normalises by: on validation
    # rooms 200-203 (sensor strength 0.5) a wrong top-1 match took p > 0.5 of the filter's association softmax for
    # 19-26 % of query observations at 32 dims (pca-image+llmzip 1-8 %). Global success, tau_spread 0.3 / 0.6 / 1.0 /
    # 1.6 (4 rooms x 2 filter seeds): ssr2@32 0.844 / 0.974 / 0.999 / 0.989, ssr2@8 0.934 / 0.973 / 0.992 / 0.917;
    # pca-image+llmzip@32 0.989 / 0.998 / 0.993 / 0.994 (0.6, the rule, kept for every other method).
    association_spread = 1.0
    kind_offsets = True
    config = _ssr2.SSR2Config()

    def param_shapes(self, dims, feature_dim):
        return {**super().param_shapes(dims, feature_dim), "s2.weight": (max(dims), feature_dim), "s2.bias": (max(dims),),
                "s2.share": (len(dims),), "s2.fit": (4,)}

    def check_params(self, params, dims, feature_dim):
        bad = super().check_params(params, dims, feature_dim)
        if bad:
            return bad
        share = params["s2.share"]
        if np.any(share < 0) or np.any(share > 1):
            return f"'s2.share' holds caption shares outside [0, 1]: {share.tolist()}"
        return None

    def hyperparameters(self, cfg):
        """The settings of `cfg` where it is ssr2's, else its validated defaults (an SSRConfig says nothing here)."""
        return (cfg if isinstance(cfg, _ssr2.SSR2Config) else self.config).hyperparameters()

    def fit_params(self, features, text_emb, dims, seed, ssr_cfg, progress, views=None, ssr2_cfg=None, kinds=None):
        params, fitted = _ssr2.train_ssr2(features, text_emb, views, dims, ssr2_cfg or self.config, seed, progress,
                                          kinds=kinds)
        # how the fit went travels with the codec: [epoch kept, held-out R@1 at the start, kept, views trained on]
        # (-1: not measured, no views; a container's parameters must be finite)
        params["s2.fit"] = np.array([fitted["epoch"], fitted.get("held_r1_start", -1.0), fitted.get("held_r1", -1.0),
                                     fitted["views"]], np.float32)
        return params

    def text_weight(self, cfg):
        return TEXT_WEIGHT  # the header's weight; the match uses the stored per-size shares (text_weight_for)

    def text_weight_for(self, params, dims, c, text_weight):
        return _ssr2.share_for(params, dims, c)

    def project(self, params, features, text_emb, c):
        return _ssr2.project(params, features, c)


METHODS: dict[str, Method] = {m.name: m for m in (Full(), SSR(), PCAImage(), AEImage(), PCAText(), PCAImageLLMZip(),
                                                  SSR2(), JPEG(), JPEG2000(), Hyperprior())}
VECTOR_METHODS = tuple(n for n, m in METHODS.items() if not m.image)
IMAGE_METHODS = tuple(n for n, m in METHODS.items() if m.image)


REFERENCE = Full.name  # the uncompressed map: the row every compressed method is compared with
PLUGIN_GROUP = "ssrloc.methods"  # entry-point group of methods other packages add (docs/extending.md)


def register_method(method: Method) -> Method:
    """Add a compression method to the registry every command reads (`compress --method`, `eval --methods`, the
    container reader). Its name must be new (a built-in is never replaced). Returns it."""
    if not isinstance(method, Method) or not isinstance(getattr(method, "name", None), str) or not method.name:
        raise UsageError(f"{method!r} is not a Method instance with a name", param="method")
    if method.name in METHODS and type(METHODS[method.name]) is not type(method):
        raise UsageError(f"a method named {method.name!r} is registered already ({type(METHODS[method.name]).__name__})",
                         param="method")
    METHODS[method.name] = method
    return method


def load_plugins() -> list[str]:
    """Register the methods installed packages declare under the `ssrloc.methods` entry-point group (each entry
    point: a Method subclass or instance). Returns their names; a broken plugin is a UsageError naming it."""
    names = []
    for ep in entry_points(group=PLUGIN_GROUP):
        try:
            obj = ep.load()
            names.append(register_method(obj() if isinstance(obj, type) else obj).name)
        except UsageError:
            raise
        except Exception as e:  # a plugin's own failure, named
            raise UsageError(f"plugin {ep.name} ({ep.value}) failed to load: {type(e).__name__}: {e}",
                             param="method") from None
    return names


def get_method(name: str, param: str = "method") -> Method:
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise UsageError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}", param=param) from None


def is_reference(name: str) -> bool:
    """Whether a result row's method is the uncompressed reference map."""
    m = METHODS.get(name)
    return m is not None and m.reference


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
    vector_code: str = DEFAULT_CODE  # how vectors are stored: arith (entropy-coded at 4-8 bits) or fixed (vectorcode.py)

    @property
    def entropy(self) -> bool:
        """Its vectors are arithmetic-coded under the fitted per-dimension prior (variable length)."""
        return not self.method.image and entropy_coded(self.vector_code, self.bits)

    @property
    def name(self) -> str:
        return self.method.name

    @property
    def weights_hash(self) -> str:
        h = hashlib.sha256(f"{self.name}|{self.dims}|{self.bits}|{self.feature_dim}|{self.text_weight}".encode())
        for k in sorted(self.params):
            h.update(k.encode()); h.update(np.ascontiguousarray(self.params[k]).tobytes())
        return h.hexdigest()

    def check_size(self, c: int) -> None:
        if self.method.image:
            if c not in self.dims:
                raise UsageError(f"{self.name} was fitted for qualities {list(self.dims)}, not {c}", param="quality")
        elif c not in self.dims and not (self.method.nested and 1 <= c <= max(self.dims)):
            raise UsageError(f"{self.name} was fitted for dims {list(self.dims)}, not {c}", param="dims")

    def project(self, features: np.ndarray, text_emb: np.ndarray | None, c: int,
                full: np.ndarray | None = None) -> np.ndarray:
        """The unquantized c-dim vector part of each object: (N, c) float32. full: `full_projection` of these
        features, where the caller has it (the same numbers, computed once for every size)."""
        if self.method.image:
            raise UsageError(f"{self.name} stores images, not vectors", param="method")
        self.check_size(c)
        if features.ndim != 2 or features.shape[1] != self.feature_dim:
            raise UsageError(f"have shape {features.shape}, the {self.name} codec expects (N, {self.feature_dim})",
                             param="features")
        if full is not None:
            if not self.method.prefix_projection:
                raise UsageError(f"{self.name}'s sizes are not prefixes of one projection: it takes no full projection",
                                 param="full")
            if full.shape[0] != len(features) or full.shape[1] < c:
                raise UsageError(f"a full projection of shape {full.shape} does not fit {len(features)} rows at {c} dims",
                                 param="full")
            return full[:, :c]
        return self.method.project(self.params, unit_rows(features), text_emb, c)

    def full_projection(self, features: np.ndarray, text_emb: np.ndarray | None) -> np.ndarray | None:
        """The projection every size is a prefix of (Method.full_projection), or None where the method has none."""
        if not self.method.prefix_projection or features.ndim != 2 or features.shape[1] != self.feature_dim:
            return None
        return self.method.full_projection(self.params, unit_rows(features), text_emb)

    def _key(self, c: int) -> int:
        return max(self.dims) if self.method.nested else c

    def _range(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        key = self._key(c)
        return self.params[f"q.lo{key}"], self.params[f"q.hi{key}"]

    def _prior(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        key = self._key(c)
        return self.params[f"q.mode{key}"].astype(np.int64), self.params[f"q.decay{key}"].astype(np.int64)

    def vector_bytes(self, c: int) -> int | None:
        """Bytes of one stored vector of c dims (vector methods; None: entropy-coded, each its own length)."""
        return None if self.entropy else vector_bytes(c, self.bits)

    def levels(self, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> np.ndarray:
        """The quantization levels (N, c) of the objects' c-dim vectors (bits < 16)."""
        lo, hi = self._range(c)
        return to_levels(self.project(features, text_emb, c), lo, hi, self.bits)

    def encode_levels(self, levels: np.ndarray) -> list[bytes]:
        """Entropy-coded vectors of levels (N, c) under the first c dimensions' priors; a vector whose arithmetic
        code would not be shorter than its fixed-length code is stored fixed-length (the decoder tells the two
        apart by the length), so the entropy code never costs more than the fixed one."""
        c = levels.shape[1]
        modes, decays = self._prior(c)
        fixed = vector_bytes(c, self.bits)
        out = []
        for q in levels:
            code = arith_encode(q, modes, decays, self.bits)
            out.append(code if len(code) < fixed else pack_levels(q, self.bits))
        return out

    def decode_levels(self, blobs: list[bytes], c: int) -> np.ndarray:
        """Stored vectors -> (N, c) int64 levels (bits < 16)."""
        if not blobs:
            return np.zeros((0, c), np.int64)
        fixed = vector_bytes(c, self.bits)
        if self.entropy:
            modes, decays = self._prior(c)
            for b in blobs:
                if len(b) > fixed:
                    raise CodecError(f"vector of {len(b)} bytes is longer than the {fixed}-byte fixed-length code of "
                                     f"{c} dims (corrupt)")
            return np.stack([unpack_levels(b, c, self.bits) if len(b) == fixed else
                             arith_decode(b, c, modes, decays, self.bits) for b in blobs])
        return np.stack([unpack_levels(b, c, self.bits) for b in blobs])

    def encode_vectors(self, features: np.ndarray, text_emb: np.ndarray | None, c: int) -> list[bytes]:
        if self.entropy:
            return self.encode_levels(self.levels(features, text_emb, c))
        lo, hi = self._range(c)
        return [pack(v, lo, hi, self.bits) for v in self.project(features, text_emb, c)]

    def decode_vectors(self, blobs: list[bytes], c: int) -> np.ndarray:
        """Stored vector parts -> (N, c) float32 (vector methods only)."""
        if self.method.image:
            raise UsageError(f"{self.name} stores images: use decode_images and re-extract features", param="method")
        lo, hi = self._range(c)
        if self.entropy:
            return from_levels(self.decode_levels(blobs, c), lo, hi, self.bits)
        return np.stack([unpack(b, c, lo, hi, self.bits) for b in blobs]).astype(np.float32) if blobs \
            else np.zeros((0, c), np.float32)

    def encode_images(self, crops: list[np.ndarray], quality: int) -> list[bytes]:
        self.check_size(quality)
        return [self.method.encode_image(c, quality, self.params) for c in crops]

    def decode_images(self, blobs: list[bytes]) -> list[np.ndarray]:
        try:
            return [self.method.decode_image(b, self.params) for b in blobs]
        except CodecError:
            raise
        except Exception as e:  # imagecodecs raises its own error classes
            raise CodecError(f"{self.name}: corrupt image ({type(e).__name__}: {e})") from None

    def text_weight_for(self, c: int) -> float:
        """Share of the match similarity from the caption for c-dims vectors."""
        return self.method.text_weight_for(self.params, self.dims, c, self.text_weight)

    def match_vectors(self, vecs: np.ndarray, caption_emb: np.ndarray | None) -> np.ndarray:
        """(N, c) vector parts (+ caption embeddings) -> (N, M) unit match vectors."""
        if not self.method.uses_caption:
            return unit_rows(vecs)
        if caption_emb is None:
            raise UsageError(f"{self.name} matches on captions: pass their embeddings")
        return combine_image_text(vecs, caption_emb, self.text_weight_for(vecs.shape[1]))

    def query(self, features: np.ndarray, caption_emb: np.ndarray | None, c: int,
              full: np.ndarray | None = None) -> np.ndarray:
        """Live observations (K, D) (+ their captions' embeddings) -> (K, M) match vectors (full: as `project`)."""
        if self.method.image:  # the robot compares its own full feature with the re-extracted one
            return unit_rows(features)
        return self.match_vectors(self.project(features, caption_emb, c, full), caption_emb)


def check_fit_args(method: str, features: np.ndarray, text_emb: np.ndarray | None, dims, bits: int):
    """Validate a fit request -> (method, unit features, its fitted sizes, its bit depth)."""
    m = get_method(method)
    check_bits(bits)
    features = unit_rows(np.asarray(features, np.float32))
    if features.ndim != 2 or len(features) == 0:
        raise UsageError(f"nothing to fit (features of shape {features.shape})", param="features")
    if m.needs_text and text_emb is None:
        raise UsageError(f"{method} needs caption embeddings", param="text_emb")
    text_dim = None if text_emb is None else int(np.shape(text_emb)[1])
    return m, features, m.fit_sizes(dims, features.shape[1], text_dim), m.bits_for(bits)


def vector_ranges(m: Method, params: dict, features: np.ndarray, text_emb: np.ndarray | None,
                  dims: tuple[int, ...]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per stored size key: the (min, max) of the projected vectors of these objects (one key for a nested
    method). Federated training reduces these over the nodes before `set_ranges`."""
    out = {}
    for c in m.range_keys(dims):
        v = m.project(params, features, text_emb, c)
        out[c] = (v.min(0), v.max(0))
    return out


def set_ranges(m: Method, params: dict, ranges: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
    """Quantization ranges q.lo{c}, q.hi{c} from the vectors' (min, max) with a 1 % margin."""
    for c, (lo, hi) in ranges.items():
        pad = 0.01 * np.maximum(hi - lo, 1e-6)
        params[f"q.lo{c}"], params[f"q.hi{c}"] = (lo - pad).astype(np.float32), (hi + pad).astype(np.float32)
        if not (np.all(np.isfinite(params[f"q.lo{c}"])) and np.all(np.isfinite(params[f"q.hi{c}"]))):
            raise CodecError(f"{m.name}: non-finite vectors after fitting (diverged training?)")


def level_histograms(codec: MapCodec, features: np.ndarray, text_emb: np.ndarray | None) -> dict[int, np.ndarray]:
    """Per stored size key: the histogram (c, 2^bits) of the objects' quantization levels (the prior's data;
    federated training sums these over the nodes before `set_priors`)."""
    return {c: level_histogram(codec.levels(features, text_emb, c), codec.bits) for c in codec.method.range_keys(codec.dims)}


def set_priors(params: dict, hists: dict[int, np.ndarray]) -> None:
    """The entropy code's per-dimension priors q.mode{c}, q.decay{c} fitted on level histograms."""
    for c, h in hists.items():
        modes, decays = fit_prior(h)
        params[f"q.mode{c}"], params[f"q.decay{c}"] = modes.astype(np.float32), decays.astype(np.float32)


def fit(method: str, features: np.ndarray, text_emb: np.ndarray | None, dims, bits: int = 32,
        ssr_cfg: SSRConfig | None = None, seed: int = 0, progress=None, vector_code: str = DEFAULT_CODE,
        views=None, ssr2_cfg=None) -> MapCodec:
    """Fit `method` once on features (N, D) and caption embeddings (N, T) for all `dims` (image methods:
    quality levels); `seed` seeds every random draw of the fit, `ssr_cfg` how the learned methods train;
    vector_code: arith (entropy-coded vectors, the prior fitted here) or fixed (bits per coefficient);
    views: the map's single views (`ssr2.ViewSet`, unit features) for methods that train on them; ssr2_cfg: how
    ssr2 trains (default: its validated settings)."""
    m, features, dims, bits = check_fit_args(method, features, text_emb, dims, bits)
    if vector_code not in VECTOR_CODES:
        raise UsageError(f"unknown vector code {vector_code!r}; choose one of {', '.join(VECTOR_CODES)}",
                         param="vector_code")
    cfg = ssr_cfg or SSRConfig()
    seed = int(seed)
    t0 = time.perf_counter()
    params = m.fit_params(features, text_emb, dims, seed, cfg, progress, views=_unit_views(views) if m.uses_views else None,
                          ssr2_cfg=ssr2_cfg)
    codec = _quantized(m, dims, bits, params, m.text_weight(cfg), vector_code, features, text_emb)
    codec.train_s = time.perf_counter() - t0
    return codec


def _unit_views(views):
    """Training views with unit features (None stays None)."""
    return None if views is None else replace(views, features=unit_rows(np.asarray(views.features, np.float32)))


def _quantized(m: Method, dims, bits: int, params: dict, text_weight: float, vector_code: str, features: np.ndarray,
               text_emb: np.ndarray | None) -> MapCodec:
    """The fitted parameters as a codec, a vector method's quantization ranges (and entropy prior) set from these
    objects' own vectors (one range for a nested method)."""
    codec = MapCodec(m, dims, bits, features.shape[1], params, text_weight, vector_code=vector_code)
    if not m.image:
        set_ranges(m, params, vector_ranges(m, params, features, text_emb, dims))
        if codec.entropy:
            set_priors(params, level_histograms(codec, features, text_emb))
    return codec


def fit_kinds(method: str, features: np.ndarray, text_emb: np.ndarray | None, dims, kinds: np.ndarray,
              bits: int = 32, seed: int = 0, progress=None, vector_code: str = DEFAULT_CODE, views=None,
              ssr2_cfg=None) -> list[MapCodec]:
    """A cross-kind fit with a kind-conditioned start (ssr2 only, `ssr2.kind_start`): one projection G trained on
    the objects and views of every kind together, one offset per kind; returns one codec per kind (kinds (N,):
    each object's kind 0..K-1), each with G, its kind's offset and quantization ranges (and entropy prior) from its
    kind's own objects. A codec of kind k is an ordinary ssr2 codec: it decodes and matches as any other."""
    m, features, dims, bits = check_fit_args(method, features, text_emb, dims, bits)
    if not m.kind_offsets:
        raise UsageError(f"{method} has no per-kind offsets; a kind-conditioned fit is for ssr2", param="method")
    kinds = np.asarray(kinds)
    if kinds.shape != (len(features),) or not np.issubdtype(kinds.dtype, np.integer) or kinds.min() < 0:
        raise UsageError(f"kinds: want one kind index per object ({len(features)}), got shape {kinds.shape}", param="kinds")
    k_n = int(kinds.max()) + 1
    if k_n < 2 or any(not np.any(kinds == k) for k in range(k_n)):
        raise UsageError(f"a kind-conditioned fit needs objects of at least two kinds, each present (kinds {np.unique(kinds).tolist()})",
                         param="kinds")
    t0 = time.perf_counter()
    joint = m.fit_params(features, text_emb, dims, int(seed), SSRConfig(), progress, views=_unit_views(views),
                         ssr2_cfg=ssr2_cfg, kinds=kinds)
    train_s = time.perf_counter() - t0
    out = []
    for k in range(k_n):
        own = kinds == k
        params = {**joint, "s2.bias": np.ascontiguousarray(joint["s2.bias"][k])}
        codec = _quantized(m, dims, bits, params, m.text_weight(SSRConfig()), vector_code, features[own],
                           None if text_emb is None else np.asarray(text_emb)[own])
        codec.train_s = train_s
        out.append(codec)
    return out
