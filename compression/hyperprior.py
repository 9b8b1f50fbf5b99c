"""A learned image codec: the scale hyperprior of Ballé et al. 2018 ("Variational image compression with a scale
hyperprior", CompressAI's `bmshj2018-hyperprior`), trained here on rendered frames, one model for every quality.

The paper's remaining baseline (issue 25). CompressAI itself cannot be installed beside this project's CPU torch
(it pins torchvision and torch-geometric), and its pretrained weights download at run time, so the model is built
here in torch from the paper and coded with this project's exact arithmetic coder (arith.py):

    x (H, W, 3) in [0, 1] ─ g_a ─ y (H/16, W/16, M) ─ ×gain_q ─ round ─ ŷ ─ ×1/gain_q ─ g_s ─ x̂
                                 └ h_a(|y|) ─ z (H/64, W/64, N) ─ round ─ ẑ ─ h_s ─ σ (the scale of each ŷ)

g_a / g_s are four 5×5 stride-2 convolutions with GDN / inverse GDN between them, h_a / h_s the hyper transforms
(3×3 then two 5×5 stride-2 convolutions with ReLU). ẑ is coded under a learned factorised prior (the paper's
non-parametric cumulative densities, one per channel), ŷ under a zero-mean Gaussian of scale σ snapped to a fixed
log-spaced table of 64 scales, as CompressAI does. **Quality levels** 1..Q (like JPEG's quality: higher is more
bytes, better pixels) are one model with a learned per-channel gain for each (Cui et al. 2021, "asymmetric gained
VAE"): training draws a level per step with its own rate-distortion weight λ_q (CompressAI's λ for MSE
quality 1..6), so a single training run serves every size.

Stream of one image: u8 quality | varint height | varint width | u8 check | one arithmetic-coded stream of ẑ
then ŷ. The decoder recomputes σ from ẑ; `check` is a hash of the scale indices the encoder used, so a decoder
whose hyper synthesis rounds differently (another machine, another torch) stops with a CodecError instead of
decoding garbage. The hyper synthesis runs in float64 for the same reason. Symbols outside a table's range are
coded as an escape followed by an Elias-gamma code of the overflow (exact for any value).

The weights are trained once per configuration and cached by its key (`cache_root()/hyperprior/<key>`);
a container names the model by the first 128 bits of its weights hash (`identity`), as a container names its
LM: the model is shared, not stored per map. Training needs images, which this stage cannot render: the
experiments layer registers a provider (`set_training_images`); `model_for` uses it on a cache miss.

The default model (benchmarks/hyperprior_study.py, docs/hyperprior/): 15 CPU-minutes of training beat JPEG 2000
only at the low-rate end of object crops (26 dB in ≤ 196 B against 326) and lose on whole frames and above
~30 dB; its scales are narrower than its data (coded bytes 6-22 % under its own estimate) and ẑ carries 2-7 %
of the rate — an under-trained model, not the paper's.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ssrloc.core.errors import CodecError, UsageError

from .arith import Decoder, Encoder
from .lm import cache_root

SCALE_MIN, SCALE_MAX, SCALE_LEVELS = 0.11, 256.0, 64  # CompressAI's scale table bounds
TAIL = 8.0  # a Gaussian table spans ±TAIL σ (+ the escape symbol)
Z_RANGE = 48  # the factorised prior's table spans ±Z_RANGE
FREQ_BITS = 16  # integer frequencies: p · 2^16, at least 1
MODEL_VERSION = 2  # bump when the architecture or the training changes: it is part of every cache key
MAX_SIDE = 4096  # px: larger than any frame (KITTI 1241 x 376, Replica 1200 x 680); a forged header cannot ask more
ID_WORDS = 8  # the identity as 8 float32-exact 16-bit words (a codec's parameters are floating point)


@dataclass(frozen=True)
class HyperpriorConfig:
    """Architecture and training of the model; every field is part of its cache key."""

    n: int = 64  # channels of the transforms (and of z)
    m: int = 96  # channels of y
    lambdas: tuple[float, ...] = (0.0018, 0.0035, 0.0067, 0.013, 0.025, 0.0483)  # λ of quality 1..Q (MSE, 0..255)
    patch: int = 64  # training crops (px)
    batch: int = 16
    steps: int = 8000
    lr: float = 1e-3
    seed: int = 0
    data: str = "render-v1"  # names the training images (their provider and its settings)

    @property
    def qualities(self) -> tuple[int, ...]:
        return tuple(range(1, len(self.lambdas) + 1))

    @property
    def key(self) -> str:
        text = json.dumps({**asdict(self), "version": MODEL_VERSION}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _torch():
    import torch

    return torch


def _build(cfg: HyperpriorConfig):
    """The torch module of the model (torch imported lazily: the registry imports this module)."""
    torch = _torch()
    nn = torch.nn
    F = torch.nn.functional

    class GDN(nn.Module):
        """y_i = x_i / sqrt(β_i + Σ_j γ_ij x_j²) (inverse: times the root); β, γ kept non-negative as squares."""

        def __init__(self, ch: int, inverse: bool = False):
            super().__init__()
            self.inverse = inverse
            self.beta = nn.Parameter(torch.ones(ch))
            self.gamma = nn.Parameter(math.sqrt(0.1) * torch.eye(ch))

        def forward(self, x):
            beta = self.beta ** 2 + 1e-6
            gamma = (self.gamma ** 2)[:, :, None, None]
            norm = torch.sqrt(F.conv2d(x * x, gamma, beta))
            return x * norm if self.inverse else x / norm

    def conv(i, o, k=5, s=2):
        return nn.Conv2d(i, o, k, s, k // 2)

    def deconv(i, o, k=5, s=2):
        return nn.ConvTranspose2d(i, o, k, s, k // 2, output_padding=s - 1)

    class Factorized(nn.Module):
        """Ballé's non-parametric factorised density (filters 3, 3, 3), one per channel: the cumulative is
        a chain of softplus-positive matrices with tanh gates; P(v) = c(v + ½) − c(v − ½)."""

        def __init__(self, ch: int, filters=(3, 3, 3), init_scale: float = 10.0):
            super().__init__()
            dims = (1, *filters, 1)
            scale = init_scale ** (1 / (len(filters) + 1))
            self.mats, self.biases, self.factors = nn.ParameterList(), nn.ParameterList(), nn.ParameterList()
            for i in range(len(filters) + 1):
                init = math.log(math.expm1(1 / scale / dims[i + 1]))
                self.mats.append(nn.Parameter(torch.full((ch, dims[i + 1], dims[i]), init)))
                self.biases.append(nn.Parameter(torch.empty(ch, dims[i + 1], 1).uniform_(-0.5, 0.5)))
                if i < len(filters):
                    self.factors.append(nn.Parameter(torch.zeros(ch, dims[i + 1], 1)))

        def logits_cumulative(self, v):  # v (C, 1, K)
            for i, (mat, bias) in enumerate(zip(self.mats, self.biases)):
                v = torch.matmul(F.softplus(mat), v) + bias
                if i < len(self.factors):
                    v = v + torch.tanh(self.factors[i]) * torch.tanh(v)
            return v

        def likelihood(self, z):  # z (B, C, h, w)
            c = z.shape[1]
            v = z.permute(1, 0, 2, 3).reshape(c, 1, -1)
            lower, upper = self.logits_cumulative(v - 0.5), self.logits_cumulative(v + 0.5)
            sign = -torch.sign(lower + upper).detach()
            p = torch.abs(torch.sigmoid(sign * upper) - torch.sigmoid(sign * lower))
            return p.reshape(c, z.shape[0], *z.shape[2:]).permute(1, 0, 2, 3)

    class Model(nn.Module):
        def __init__(self):
            super().__init__()
            n, m = cfg.n, cfg.m
            self.g_a = nn.Sequential(conv(3, n), GDN(n), conv(n, n), GDN(n), conv(n, n), GDN(n), conv(n, m))
            self.g_s = nn.Sequential(deconv(m, n), GDN(n, True), deconv(n, n), GDN(n, True), deconv(n, n),
                                     GDN(n, True), deconv(n, 3))
            self.h_a = nn.Sequential(conv(m, n, 3, 1), nn.ReLU(), conv(n, n), nn.ReLU(), conv(n, n))
            # the last layer's output r gives σ = softplus(r) (CompressAI ends h_s with a ReLU: a unit that goes
            # negative there is dead, and once every scale sits at the floor the hyperprior is unused)
            self.h_s = nn.Sequential(deconv(n, n), nn.ReLU(), deconv(n, n), nn.ReLU(), conv(n, m, 3, 1))
            self.prior = Factorized(n)
            # per quality level: y · gain_q before rounding, ŷ · inv_gain_q before synthesis; started at the
            # quantisation step a λ-weighted MSE asks for (step ∝ λ^-1/2: the top level 1), so the levels are
            # ordered in rate from the first step
            g = torch.tensor([(lam / max(cfg.lambdas)) ** 0.5 for lam in cfg.lambdas])[:, None].repeat(1, m)
            self.gain = nn.Parameter(g.clone())
            self.inv_gain = nn.Parameter(1 / g)

        def scales(self, z_hat, shape):
            return _lower_bound(F.softplus(self.h_s(z_hat)[..., : shape[0], : shape[1]]), SCALE_MIN)

    return Model()


def _initial(cfg: HyperpriorConfig):
    """The model at its initialisation, drawn from cfg.seed (torch's layer initialisers draw from the global
    generator: it is forked, seeded and restored, so the caller's random state is untouched)."""
    torch = _torch()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        return _build(cfg)


def _lower_bound(x, bound: float):
    """max(x, bound) whose gradient still passes below the bound where it would push x up (CompressAI's
    LowerBound): a plain clamp would leave a scale or a likelihood stuck at its floor for good."""
    return _lower_bound_fn(bound).apply(x)


@functools.lru_cache(maxsize=None)
def _lower_bound_fn(bound: float):
    """The autograd function of `_lower_bound` at `bound`, defined once per bound."""
    torch = _torch()

    class LowerBound(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x):
            ctx.save_for_backward(x)
            return x.clamp_min(bound)

        @staticmethod
        def backward(ctx, grad):
            (x,) = ctx.saved_tensors
            return grad * ((x >= bound) | (grad < 0)).to(grad.dtype)

    return LowerBound


def _gaussian_likelihood(y, scale):
    torch = _torch()
    half = torch.tensor(0.5, dtype=y.dtype)
    v = torch.abs(y)
    cdf = lambda t: 0.5 * torch.erfc(-t / math.sqrt(2))  # noqa: E731
    return _lower_bound(cdf((half - v) / scale) - cdf((-half - v) / scale), 1e-9)


def _pad16(x):
    torch = _torch()
    h, w = x.shape[-2:]
    ph, pw = -h % 16, -w % 16
    if ph or pw:
        x = torch.nn.functional.pad(x, (0, pw, 0, ph), mode="replicate")
    return x


def train(cfg: HyperpriorConfig, images: list[np.ndarray], progress: Callable[[int, int], None] | None = None):
    """Train the model on random `cfg.patch` crops of `images` (uint8 (H, W, 3), each at least that size);
    deterministic given cfg.seed (its own torch generator). Returns the torch module."""
    torch = _torch()
    images = [np.asarray(im) for im in images if min(np.asarray(im).shape[:2]) >= cfg.patch]
    if not images:
        raise UsageError(f"hyperprior: no training image of at least {cfg.patch} px", param="images")
    gen = torch.Generator().manual_seed(cfg.seed)
    model = _initial(cfg)
    stack = [torch.from_numpy(np.array(im, np.uint8)).permute(2, 0, 1) for im in images]
    lambdas = torch.tensor(cfg.lambdas, dtype=torch.float32)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [int(cfg.steps * 0.8)], 0.1)
    p = cfg.patch
    for step in range(cfg.steps):
        idx = torch.randint(len(stack), (cfg.batch,), generator=gen)
        batch = []
        for i in idx.tolist():
            im = stack[i]
            r = int(torch.randint(im.shape[1] - p + 1, (1,), generator=gen))
            c = int(torch.randint(im.shape[2] - p + 1, (1,), generator=gen))
            crop = im[:, r:r + p, c:c + p]
            if bool(torch.rand(1, generator=gen) < 0.5):
                crop = crop.flip(-1)
            batch.append(crop)
        x = torch.stack(batch).float() / 255.0
        q = torch.randint(len(cfg.lambdas), (cfg.batch,), generator=gen)
        loss = _rd_loss(model, x, q, lambdas[q], gen)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if progress:
            progress(step + 1, cfg.steps)
    return model.eval()


def _rd_loss(model, x, q, lam, gen):
    """λ_q · 255² · MSE + bits per pixel; rates on uniform-noise latents, the synthesis on rounded ones
    (straight-through), as CompressAI's mixed quantisation."""
    torch = _torch()
    y = model.g_a(x) * model.gain[q][:, :, None, None]
    z = model.h_a(torch.abs(y))
    z_noisy = z + torch.rand(z.shape, generator=gen) - 0.5
    z_hat = z + (torch.round(z) - z).detach()
    scale = model.scales(z_hat, y.shape[-2:])
    y_noisy = y + torch.rand(y.shape, generator=gen) - 0.5
    y_hat = y + (torch.round(y) - y).detach()
    x_hat = model.g_s(y_hat * model.inv_gain[q][:, :, None, None])
    pixels = x.shape[0] * x.shape[2] * x.shape[3]
    bits = -(torch.log2(_gaussian_likelihood(y_noisy, scale)).sum()
             + torch.log2(_lower_bound(model.prior.likelihood(z_noisy), 1e-9)).sum())
    mse = ((x_hat - x) ** 2).mean((1, 2, 3))
    return (lam * 255 ** 2 * mse).mean() + bits / pixels


# ------------------------------------------------------------------ the coder
def _freqs(p: np.ndarray) -> np.ndarray:
    """Probabilities (..., V) -> cumulative integer frequencies (..., V + 2) with an escape symbol last."""
    f = np.maximum(1, np.round(p * (1 << FREQ_BITS))).astype(np.int64)
    f = np.concatenate([f, np.ones(f.shape[:-1] + (1,), np.int64)], -1)
    cum = np.zeros(f.shape[:-1] + (f.shape[-1] + 1,), np.int64)
    np.cumsum(f, -1, out=cum[..., 1:])
    return cum


def _bit(enc: Encoder, b: int) -> None:
    enc.encode(b, b + 1, 2)


def _put_escape(enc: Encoder, v: int, radius: int) -> None:
    """A value outside ±radius: its sign, then Elias gamma of |v| − radius."""
    _bit(enc, int(v < 0))
    n = abs(v) - radius
    nb = n.bit_length()
    for _ in range(nb - 1):
        _bit(enc, 0)
    for k in range(nb - 1, -1, -1):
        _bit(enc, (n >> k) & 1)


def _get_escape(dec: Decoder, radius: int) -> int:
    neg = dec.decode(_BIT)
    zeros = 0
    while dec.decode(_BIT) == 0:
        zeros += 1
        if zeros > 40:
            raise CodecError("hyperprior: corrupt stream (escape code too long)")
    n = 1
    for _ in range(zeros):
        n = 2 * n + dec.decode(_BIT)
    return -(n + radius) if neg else n + radius


_BIT = np.array([0, 1, 2], np.int64)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        if pos >= len(data) or shift > 28:
            raise CodecError("hyperprior: truncated or corrupt image header")
        b = data[pos]
        n |= (b & 0x7F) << shift
        pos += 1
        shift += 7
        if not b & 0x80:
            return n, pos


class HyperpriorCodec:
    """A trained model with its integer coding tables; `encode`/`decode` one uint8 image at a quality level."""

    def __init__(self, cfg: HyperpriorConfig, model):
        torch = _torch()
        self.cfg = cfg
        self.model = model.eval()
        self._hyper = None  # h_s in float64 (the scales both sides must agree on)
        self.identity = weights_hash(model)
        self.scale_table = np.exp(np.linspace(math.log(SCALE_MIN), math.log(SCALE_MAX), SCALE_LEVELS))
        with torch.no_grad():
            v = torch.arange(-Z_RANGE, Z_RANGE + 1, dtype=torch.float32)
            pz = model.prior.likelihood(v.reshape(1, 1, 1, -1).expand(1, cfg.n, 1, -1))[0, :, 0].double().numpy()
        self._z_cum = _freqs(pz)  # (N, 2 Z_RANGE + 2): values −Z_RANGE..Z_RANGE, escape
        self._y_cum, self._y_radius = [], []
        from scipy.special import ndtr

        for s in self.scale_table:
            r = int(math.ceil(TAIL * s))
            v = np.arange(-r, r + 1, dtype=np.float64)
            self._y_cum.append(_freqs(ndtr((v + 0.5) / s) - ndtr((v - 0.5) / s)))
            self._y_radius.append(r)
        self._lock = threading.Lock()

    def _scale_index(self, z_hat, hw) -> np.ndarray:
        torch = _torch()
        with self._lock:
            if self._hyper is None:
                import copy

                self._hyper = copy.deepcopy(self.model.h_s).double().eval()
            with torch.no_grad():
                r = self._hyper(z_hat.double())[0, :, : hw[0], : hw[1]]
                s = torch.nn.functional.softplus(r).clamp_min(SCALE_MIN).numpy()
        # the table entry nearest in log scale at or above σ (a slightly wider Gaussian costs little)
        return np.clip(np.searchsorted(self.scale_table, s * (1 - 1e-12)), 0, SCALE_LEVELS - 1)

    def _latents(self, img: np.ndarray, quality: int):
        torch = _torch()
        x = _pad16(torch.from_numpy(np.array(img, np.uint8)).permute(2, 0, 1)[None].float() / 255.0)
        with torch.no_grad():
            y = self.model.g_a(x) * self.model.gain[quality - 1][None, :, None, None]
            z_hat = torch.round(self.model.h_a(torch.abs(y)))
        return torch.round(y), z_hat

    def rate_estimate(self, img: np.ndarray, quality: int) -> tuple[float, float]:
        """The model's own code length of an image in bits, (ŷ, ẑ): −log2 of the likelihoods it trained on,
        at the unsnapped scales. A coded stream far from it means the tables or the model are broken."""
        torch = _torch()
        y_hat, z_hat = self._latents(np.asarray(img), self.check_quality(quality))
        with torch.no_grad():
            s = self.model.scales(z_hat, y_hat.shape[-2:])
            by = -torch.log2(_gaussian_likelihood(y_hat, s)).sum()
            bz = -torch.log2(self.model.prior.likelihood(z_hat).clamp_min(1e-9)).sum()
        return float(by), float(bz)

    def check_quality(self, quality: int) -> int:
        if int(quality) not in self.cfg.qualities:
            raise UsageError(f"hyperprior quality levels are {list(self.cfg.qualities)}, not {quality}", param="quality")
        return int(quality)

    def encode(self, img: np.ndarray, quality: int) -> bytes:
        img = np.asarray(img)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or min(img.shape[:2]) < 1 \
                or max(img.shape[:2]) > MAX_SIDE:
            raise UsageError(f"hyperprior codes uint8 (H, W, 3) images of at most {MAX_SIDE} px a side, got {img.dtype} "
                             f"{img.shape}", param="crop")
        quality = self.check_quality(quality)
        y_hat, z_hat = self._latents(img, quality)
        idx = self._scale_index(z_hat, y_hat.shape[-2:])
        enc = Encoder()
        zq = z_hat[0].numpy().astype(np.int64)
        for c in range(zq.shape[0]):
            cum = self._z_cum[c]
            for v in zq[c].ravel().tolist():
                self._put(enc, cum, v, Z_RANGE)
        yq = y_hat[0].numpy().astype(np.int64)
        for v, s in zip(yq.ravel().tolist(), idx.ravel().tolist()):
            self._put(enc, self._y_cum[s], v, self._y_radius[s])
        head = bytes([quality]) + _varint(img.shape[0]) + _varint(img.shape[1]) + bytes([_check(idx)])
        return head + enc.finish()

    @staticmethod
    def _put(enc: Encoder, cum: np.ndarray, v: int, radius: int) -> None:
        total = int(cum[-1])
        if -radius <= v <= radius:
            enc.encode(int(cum[v + radius]), int(cum[v + radius + 1]), total)
        else:
            enc.encode(int(cum[-2]), total, total)
            _put_escape(enc, v, radius)

    @staticmethod
    def _get(dec: Decoder, cum: np.ndarray, radius: int) -> int:
        s = dec.decode(cum)
        return s - radius if s < 2 * radius + 1 else _get_escape(dec, radius)

    def decode(self, data: bytes) -> np.ndarray:
        torch = _torch()
        data = bytes(data)
        if len(data) < 4:
            raise CodecError(f"hyperprior: {len(data)}-byte image stream is truncated")
        quality = data[0]
        if quality not in self.cfg.qualities:
            raise CodecError(f"hyperprior: stream says quality {quality}; this model has {list(self.cfg.qualities)}")
        h, pos = _read_varint(data, 1)
        w, pos = _read_varint(data, pos)
        if not (1 <= h <= MAX_SIDE and 1 <= w <= MAX_SIDE) or pos >= len(data):
            raise CodecError(f"hyperprior: corrupt image header ({h} x {w})")
        check = data[pos]
        hy, wy = -(-h // 16), -(-w // 16)
        hz, wz = -(-hy // 4), -(-wy // 4)
        dec = Decoder(data[pos + 1:])
        zq = np.empty((self.cfg.n, hz * wz), np.int64)
        for c in range(self.cfg.n):
            cum = self._z_cum[c]
            for k in range(hz * wz):
                zq[c, k] = self._get(dec, cum, Z_RANGE)
        z_hat = torch.from_numpy(zq.reshape(1, self.cfg.n, hz, wz).astype(np.float32))
        idx = self._scale_index(z_hat, (hy, wy))
        if _check(idx) != check:
            raise CodecError("hyperprior: the scales recomputed from the stream differ from the encoder's (corrupt "
                             "stream, or another model / torch build)")
        yq = np.empty(idx.size, np.int64)
        for k, s in enumerate(idx.ravel().tolist()):
            yq[k] = self._get(dec, self._y_cum[s], self._y_radius[s])
            if dec.overrun > 64:
                raise CodecError("hyperprior: corrupt stream (decoded past its end)")
        y_hat = torch.from_numpy(yq.reshape(1, self.cfg.m, hy, wy).astype(np.float32))
        with torch.no_grad():
            x = self.model.g_s(y_hat * self.model.inv_gain[quality - 1][None, :, None, None])
        x = x[0, :, :h, :w].clamp(0, 1).permute(1, 2, 0).numpy()
        return np.round(x * 255).astype(np.uint8)


def _check(idx: np.ndarray) -> int:
    return hashlib.blake2b(np.ascontiguousarray(idx, np.int16).tobytes(), digest_size=1).digest()[0]


def weights_hash(model) -> str:
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(np.ascontiguousarray(v.detach().numpy()).tobytes())
    return h.hexdigest()


def identity_words(identity: str) -> np.ndarray:
    """The first 128 bits of a model identity as ID_WORDS float32-exact 16-bit words (a codec parameter)."""
    return np.array([int(identity[4 * i:4 * i + 4], 16) for i in range(ID_WORDS)], np.float32)


def words_identity(words: np.ndarray) -> str:
    return "".join(f"{int(w):04x}" for w in np.asarray(words).ravel())


# ------------------------------------------------------------------ the cache
_TRAINING_IMAGES: Callable | None = None
_LOADED: dict[str, HyperpriorCodec] = {}
_LOAD_LOCK = threading.Lock()


def set_training_images(provider: Callable[[HyperpriorConfig, Callable | None], list[np.ndarray]]) -> None:
    """Register what renders the training images (the experiments layer: this stage cannot render)."""
    global _TRAINING_IMAGES
    _TRAINING_IMAGES = provider


def model_path(cfg: HyperpriorConfig) -> Path:
    return cache_root() / "hyperprior" / f"{cfg.key}.safetensors"


def model_for(cfg: HyperpriorConfig, progress: Callable[[int, int], None] | None = None,
              train_if_missing: bool = True) -> HyperpriorCodec:
    """The trained model of `cfg`: loaded from the cache, else trained once (on the registered training
    images) and written there atomically."""
    with _LOAD_LOCK:
        if cfg.key in _LOADED:
            return _LOADED[cfg.key]
        path = model_path(cfg)
        torch = _torch()
        model = _initial(cfg)
        if path.exists():
            from safetensors.torch import load_file

            try:
                model.load_state_dict(load_file(str(path)))
            except Exception as e:  # noqa: BLE001 - a damaged cache entry is retrained, never used
                raise CodecError(f"{path}: damaged hyperprior cache entry ({e}); delete it to retrain") from None
        elif not train_if_missing:
            raise CodecError(f"hyperprior model {cfg.key} is not in the cache ({path})")
        else:
            if _TRAINING_IMAGES is None:
                raise CodecError("hyperprior: no trained model in the cache and no training images registered "
                                 "(import ssrloc.experiments, or train one with compression.hyperprior.train)")
            images = _TRAINING_IMAGES(cfg, None)
            with torch.enable_grad():
                model = train(cfg, images, progress)
            save_model(model, path)
        codec = HyperpriorCodec(cfg, model)
        _LOADED[cfg.key] = codec
        return codec


def save_model(model, path: Path) -> None:
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{threading.get_ident()}")
    save_file({k: v.detach().contiguous() for k, v in model.state_dict().items()}, str(tmp))
    tmp.replace(path)


def find_codec(identity: str) -> HyperpriorCodec | None:
    """A loaded model whose identity starts with `identity` (a container's stored prefix)."""
    return next((c for c in _LOADED.values() if c.identity.startswith(identity)), None)
