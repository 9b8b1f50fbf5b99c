"""SSR: Similarity Space Replication (paper §3.3).

An MLP G maps a full image feature z (D,) to ẑ (C_max,). For every nested prefix size c in C
(Matryoshka), the student vector s_c = [a · n(ẑ[:c]) ⊕ b · n(t)] (n = L2 normalisation, t the caption's
text embedding, a = sqrt(1 - w_t), b = sqrt(w_t), so a² + b² = 1 and the student cosine is
(1 - w_t) cos(ẑ) + w_t cos(t) for the text weight w_t) gives a student similarity matrix S_c = s_c s_cᵀ,
pushed towards the teacher T = n(z) n(z)ᵀ row by row:

    L = Σ_c Σ_i KL( softmax(T_i / τ_t) ‖ softmax(S_c,i / τ_s) )          # SSR eq. (1)-(2)

Choices: forward KL (teacher ‖ student: the student must put mass wherever the teacher does; the paper
writes KL(student ‖ teacher), `kl="reverse"`, compared in docs/codec_study/); the
diagonal is excluded from both softmaxes (self-similarity is 1 for both and carries no information).
Mini-batches of `batch` objects, so memory grows with batch², not N². Student inputs get feature noise
(augmentation) so G generalises from the map's fused features to single-view query features.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssrloc.core.config import Rule, check_fields


@dataclass(frozen=True)
class SSRConfig:
    """How G is trained (the sizes it serves and the seed are the fit's arguments, not settings)."""

    hidden: int = 512
    text_weight: float = 0.5  # w_t: share of the student (and match) similarity that comes from the caption
    tau_teacher: float = 0.05
    tau_student: float = 0.05
    epochs: int = 300
    batch: int = 256
    lr: float = 2e-3
    weight_decay: float = 1e-4
    noise: float = 0.3  # augmentation: noise norm relative to the feature norm
    kl: str = "forward"  # "forward" KL(teacher ‖ student) or "reverse" KL(student ‖ teacher), the paper's

    def __post_init__(self):
        check_fields(self, {"hidden": Rule(int, 0, 65536), "text_weight": Rule(float, 0.0, 1.0),
                            "tau_teacher": Rule(float, 1e-6, 1e6), "tau_student": Rule(float, 1e-6, 1e6),
                            "epochs": Rule(int, 1, 100_000), "batch": Rule(int, 2, 1 << 20), "lr": Rule(float, 0.0, 10.0),
                            "weight_decay": Rule(float, 0.0, 10.0), "noise": Rule(float, 0.0, 100.0),
                            "kl": Rule(str, choices=("forward", "reverse"))})

    def hyperparameters(self) -> dict:
        """What a codec file records about how G was trained."""
        return {"hidden": self.hidden, "text_weight": self.text_weight, "tau_teacher": self.tau_teacher,
                "tau_student": self.tau_student, "epochs": self.epochs, "batch": self.batch, "lr": self.lr,
                "weight_decay": self.weight_decay, "noise": self.noise, "kl": self.kl}


def build_mlp(d_in: int, hidden: int, d_out: int):
    """G: Linear-GELU-Linear-GELU-Linear, or a single Linear map when hidden == 0."""
    import torch.nn as nn

    if hidden == 0:
        return nn.Sequential(nn.Linear(d_in, d_out))
    return nn.Sequential(nn.Linear(d_in, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, d_out))


def image_text_weights(text_weight: float) -> tuple[float, float]:
    """(a, b) of the student / match vector [a·n(v) ⊕ b·n(t)]: a = sqrt(1 - w_t), b = sqrt(w_t).  SSR eq. (1)."""
    if not 0.0 <= text_weight <= 1.0:
        raise ValueError(f"text weight must be in [0, 1], got {text_weight}")
    return float(np.sqrt(1.0 - text_weight)), float(np.sqrt(text_weight))


def student_vectors(z_hat, text, c: int, text_weight: float):
    """[a n(ẑ[:c]) ⊕ b n(t)] : (B, c + T), unit norm (torch). text may be None (image part only)."""
    import torch
    import torch.nn.functional as F

    img = F.normalize(z_hat[:, :c], dim=-1)
    if text is None:
        return img
    a, b = image_text_weights(text_weight)
    return torch.cat([a * img, b * F.normalize(text, dim=-1)], dim=-1)


def ssr_loss(z, z_hat, text, dims, cfg: SSRConfig):
    """Σ_c mean_i KL(softmax(T_i/τ_t) ‖ softmax(S_c,i/τ_s)), diagonal excluded.  z (B, D), z_hat (B, C), text (B, T)."""
    import torch
    import torch.nn.functional as F

    zn = F.normalize(z, dim=-1)
    eye = torch.eye(len(z), dtype=torch.bool)
    teacher = (zn @ zn.T / cfg.tau_teacher).masked_fill(eye, -1e9)
    log_p = F.log_softmax(teacher, dim=-1)
    loss = z.new_zeros(())
    for c in dims:
        s = student_vectors(z_hat, text, c, cfg.text_weight)
        student = (s @ s.T / cfg.tau_student).masked_fill(eye, -1e9)
        log_q = F.log_softmax(student, dim=-1)
        if cfg.kl == "forward":
            loss = loss + F.kl_div(log_q, log_p, log_target=True, reduction="batchmean")  # KL(p ‖ q)
        else:
            loss = loss + F.kl_div(log_p, log_q, log_target=True, reduction="batchmean")  # KL(q ‖ p)
    return loss


def mlp_forward(params: dict[str, np.ndarray], prefix: str, x: np.ndarray) -> np.ndarray:
    """Numpy forward of a Linear-GELU-...-Linear stored as torch state_dict keys prefix{0,2,4,...}.weight/bias."""
    from scipy.special import erf

    layers = sum(1 for k in params if k.startswith(prefix) and k.endswith(".weight"))
    h = x.astype(np.float32)
    for i in range(layers):
        h = h @ params[f"{prefix}{2 * i}.weight"].T + params[f"{prefix}{2 * i}.bias"]
        if i < layers - 1:
            h = 0.5 * h * (1 + erf(h / np.sqrt(2)))
    return h.astype(np.float32)


class SSRTrainer:
    """G, its optimiser and the data of one node: `epoch()` runs one pass over the node's objects. Used by
    `train_ssr` (one node holds everything) and by federated training (`federated.py`: each node runs local
    epochs, then the nodes average G's weights). Deterministic for a given `seed` and `data_seed`."""

    def __init__(self, features: np.ndarray, text_emb: np.ndarray, dims: tuple[int, ...], cfg: SSRConfig, seed: int,
                 data_seed: int | None = None):
        import torch

        self.cfg, self.dims = cfg, tuple(dims)
        self.g = torch.Generator().manual_seed(seed if data_seed is None else data_seed)
        self.n, d = features.shape
        with torch.random.fork_rng():  # nn.Linear init draws from the default generator: seed it without leaking
            torch.manual_seed(seed)
            self.model = build_mlp(d, cfg.hidden, max(self.dims))
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.z = torch.from_numpy(np.ascontiguousarray(features, np.float32))
        self.t = torch.from_numpy(np.ascontiguousarray(text_emb, np.float32))
        self.d = d

    def epoch(self) -> float:
        """One pass in mini-batches of cfg.batch (the similarity loss within each batch) -> the mean loss."""
        import torch

        cfg, n = self.cfg, self.n
        self.model.train()
        perm = torch.randperm(n, generator=self.g)
        steps = max(1, int(np.ceil(n / cfg.batch)))
        total = 0.0
        for s in range(steps):
            idx = perm[s * cfg.batch:(s + 1) * cfg.batch]
            if len(idx) < 2:
                continue
            zb = self.z[idx]
            noisy = zb + cfg.noise * zb.norm(dim=-1, keepdim=True) * torch.randn(zb.shape, generator=self.g) / np.sqrt(self.d)
            loss = ssr_loss(zb, self.model(noisy), self.t[idx], self.dims, cfg)
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
            total += loss.item()
        return total / steps

    def state(self) -> dict:
        self.model.eval()
        return {k: v.detach().clone() for k, v in self.model.state_dict().items()}


def train_ssr(features: np.ndarray, text_emb: np.ndarray, dims: tuple[int, ...], cfg: SSRConfig = SSRConfig(),
              seed: int = 0, progress=None):
    """Fit G for the nested sizes `dims` on one node's objects: features (N, D) float32, text_emb (N, T) ->
    (state_dict, loss history). Deterministic for a given seed (torch.Generator), single code path on CPU."""
    trainer = SSRTrainer(features, text_emb, dims, cfg, seed)
    history = []
    for epoch in range(cfg.epochs):
        history.append(trainer.epoch())
        if progress:
            progress(epoch + 1, cfg.epochs)
    return trainer.state(), history
