"""ssr2: a learned codec that aims at what localization matches, not at replicating the image feature.

SSR (ssr.py, the paper's) trains G to replicate the full image feature's similarities. Where the caption
knows what the image feature does not, that target cannot beat PCA + the same caption (issue 26). ssr2 changes
the target and the start:

* **Target: single views to their object.** The mapper keeps, per object, some of the detections it fused into
  it, each with its own feature and its own caption (`mapping.MapViews`, the mapper's association, no ground
  truth): exactly what the robot will observe. For every nested size c (Matryoshka, as SSR) the map vector of
  object i is m_c(i) = [a_c n(G(F_i)[:c]) ⊕ b_c n(T_i)] and a view v is q_c(v) = [a_c n(G(f_v)[:c]) ⊕ b_c n(t_v)];
  the loss is the listwise cross-entropy of each view against all the map's objects,

      L = Σ_c mean_v −log softmax_i(q_c(v) · m_c(i) / τ)[owner(v)],

  with the view's own object compared *without that view* (leave-one-out: its fused feature rebuilt from the
  other kept views' sum), so that G does not learn that a view resembles a mean it is part of.
* **The caption's share can be learned per size**: a_c² = 1 − w_c, b_c² = w_c, w_c = sigmoid(θ_c), trained with G
  (`share_lr` > 0; the baselines fix w at 0.5). Stored in the codec (`s2.share`) and used by every match, budgeted
  maps included. Validation rejects the learned share (below), so the default keeps 0.5.
* **A start that is never worse than PCA**: G is one linear map initialised to the PCA projection of the map's
  features (w_c = 0.5: exactly `pca-image+llmzip`); a share of the views (`holdout`) is held out and the state
  kept is the best of the evaluated epochs on them, epoch 0 (the PCA start) included.

Without views (a map made with `keep_views` 0, or a codec fitted on features alone) there is nothing to learn
from and ssr2 is its PCA start, recorded as such in the provenance.

Validation (rooms 100 / 101, the mapper's 16 views per object, 8-bit, mean R@1 of the query traversal at
4 / 8 / 16 / 32 dims; `benchmarks/ssr2_study.py`, docs/ssr2/validation.md): views, share fixed at 0.5
.181 / .240 / .275 / .329 (the default); the same with the share learned .132 / .197 / .237 / .302; without
leave-one-out .125 / .186 / .210 / .257; τ 0.05 .138 / .204 / .225 / .263; 100 epochs .137 / .202 / .219 / .268;
view noise 1.0, learned / fixed share .177 / .189 / .211 / .274 and .169 / .202 / .212 / .249; SSR's similarity KL
towards the fused image-and-caption teacher .188 / .178 / .181 / .175; views + that KL .145 / .174 / .210 / .288;
pca-image+llmzip .190 / .180 / .185 / .178; ssr .162 / .166 / .165 / .164.

The temperature, again (validation rooms 200-203, sensor strength 0.5, `ssr2_study.py --spread 0.6,1.0`): R@1 is
not what the filter weighs. The queries' mean log-probability of their true object under the filter's association
softmax is: at τ 0.1 ssr2 retrieves better than pca-image+llmzip (.212 vs .195 at 8 dims) and puts *less* mass on
the truth (−3.26 vs −2.35 at spread 0.6), so success did not follow R@1. τ 0.2 / 0.3 / 0.5: R@1 .251 / .275 / .280,
log-probability −2.80 / −2.45 / −2.19 (0.7 and 1.0 keep the PCA start); picking the epoch by the held-out views'
log-probability instead of their R@1 (a variant tried at stop 45, not kept) gave .211 / −3.09 (at spread 1.0).
Rooms train at τ 0.5 (the kind profile's `ssr2`); on 2 validation streets and 2 apartments τ 0.5 loses R@1 (.100 vs
.110 and .318 vs .404 at 8 dims), so they keep 0.1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssrloc.core.config import Rule, check_fields
from ssrloc.core.geometry import unit_rows

from .pca import pca


TARGETS = ("views", "fused", "both")


@dataclass(frozen=True)
class SSR2Config:
    """How ssr2 trains (chosen on validation rooms 100 / 101; see the module docstring)."""

    epochs: int = 300
    lr: float = 1e-3  # G
    # the per-size caption shares θ_c: learned at 0.05, but validation rejects it (the map's own views resemble their
    # fused object more than a later traversal's detections do, so the learned share drops the caption to ~0.02-0.2
    # and R@1 falls by 0.03-0.05): the default keeps every size's share at 0.5, the baselines' rule
    share_lr: float = 0.0
    tau: float = 0.1  # rooms train at 0.5: the room profile's (ssrloc/experiments/profile.py, validation there)
    holdout: float = 0.2  # share of the views held out to pick the epoch (never worse than the PCA start on them)
    batch: int = 4096  # views per step (one map's views fit in one: full-batch steps; a corpus goes in batches)
    check_every: int = 25  # epochs between held-out evaluations
    leave_one_out: bool = True
    noise: float = 0.0  # training views get x + noise·‖x‖·ε/√D each step (a later traversal's views lie farther away)
    # what the student is trained towards: "views" (the loss above), "fused" (SSR's similarity KL towards a teacher
    # that fuses image and caption similarity, its caption weight the one whose full-feature match retrieves the
    # views best), or "both" (their sum). Validation chose "views" (module docstring)
    target: str = "views"
    # a cross-kind fit (kinds given): each kind's views weigh the same in the loss and the held-out R@1 that picks
    # the epoch, however many views it has (False: every view alike)
    kind_balance: bool = False

    def __post_init__(self):
        check_fields(self, {"epochs": Rule(int, 0, 100_000), "lr": Rule(float, 0.0, 10.0), "share_lr": Rule(float, 0.0, 10.0),
                            "tau": Rule(float, 1e-6, 1e6), "holdout": Rule(float, 0.0, 0.9), "batch": Rule(int, 1, 1 << 24),
                            "check_every": Rule(int, 1, 100_000), "leave_one_out": Rule(bool),
                            "noise": Rule(float, 0.0, 100.0), "kind_balance": Rule(bool),
                            "target": Rule(str, choices=TARGETS)})

    def hyperparameters(self) -> dict:
        return {"epochs": self.epochs, "lr": self.lr, "share_lr": self.share_lr, "tau": self.tau,
                "holdout": self.holdout, "batch": self.batch, "check_every": self.check_every, "leave_one_out": self.leave_one_out,
                "noise": self.noise, "target": self.target, **({"kind_balance": True} if self.kind_balance else {})}


@dataclass(frozen=True)
class ViewSet:
    """Training views: features (V, D) unit rows, their captions' embeddings (V, T), owner (V,) object index.
    Views of several maps (a fleet codec's corpus) carry `group` (V,) and `object_group` (N,), the map each view and
    object comes from: a view is compared with its own map's objects only (a robot localizes in one map)."""

    features: np.ndarray
    text: np.ndarray
    owner: np.ndarray
    group: np.ndarray | None = None
    object_group: np.ndarray | None = None

    def __post_init__(self):
        if self.features.ndim != 2 or self.text.shape[0] != len(self.features) or self.owner.shape != (len(self.features),):
            raise ValueError(f"views: features {self.features.shape}, text {self.text.shape}, owner {self.owner.shape}")
        if (self.group is None) != (self.object_group is None) or (
                self.group is not None and (self.group.shape != self.owner.shape
                                            or np.any(self.object_group[self.owner] != self.group))):
            raise ValueError("views: `group` and `object_group` go together and a view's group is its owner's")

    def __len__(self) -> int:
        return len(self.features)


def pca_start(features: np.ndarray, c_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(W (c_max, D), b (c_max,)) of the PCA projection x -> P (x − μ), as `pca-image` fits it."""
    return projection(*pca(features, c_max))


def kind_start(features: np.ndarray, kinds: np.ndarray, c_max: int) -> tuple[np.ndarray, np.ndarray]:
    """A cross-kind start: (W (c_max, D), b (K, c_max)), one projection for every kind and one offset per kind
    (kinds (N,): each object's kind, 0..K-1). W is the top c_max principal directions of the kinds' own scatters,
    each about its own kind's mean and scaled to unit total variance (every kind weighs the same, however many
    objects or however spread it is), b_k = −W μ_k. The pooled PCA start spends its first directions on the gap
    between the kinds' means and on the more spread kind (benchmarks/cross_kind_subspace.py); this start has
    neither."""
    kinds = np.asarray(kinds)
    k_n = int(kinds.max()) + 1
    if kinds.shape != (len(features),) or kinds.min() < 0 or any(not np.any(kinds == k) for k in range(k_n)):
        raise ValueError(f"kinds: want one index 0..K-1 per object, every kind present; got shape {kinds.shape}")
    x = np.asarray(features, np.float64)
    means = np.stack([x[kinds == k].mean(0) for k in range(k_n)])
    parts = []
    for k in range(k_n):
        xc = x[kinds == k] - means[k]
        parts.append(xc / np.sqrt(max(float((xc**2).sum()), 1e-12)))
    _, comps = pca(np.concatenate(parts), c_max)  # the parts are centred: pca's own mean is ~0 and leaves W alone
    W = comps.astype(np.float32)
    return W, (-(means @ W.T.astype(np.float64))).astype(np.float32)


def projection(mean: np.ndarray, comps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(W, b) of x -> comps (x − mean)."""
    return comps.astype(np.float32), (-(comps @ mean)).astype(np.float32)


def shares_of(theta: np.ndarray) -> np.ndarray:
    return (1.0 / (1.0 + np.exp(-np.asarray(theta, np.float64)))).astype(np.float32)


def teacher_weight(features: np.ndarray, text: np.ndarray, views: ViewSet) -> float:
    """The caption weight β in [0, 1] (steps of 0.1) whose full-feature match (1 − β) cos(image) + β cos(caption)
    retrieves the views' own objects best (the "fused" target's teacher; ties: the smaller β)."""
    img = unit_rows(views.features) @ unit_rows(features).T
    txt = unit_rows(views.text) @ unit_rows(text).T
    acc = [float(((1 - b) * img + b * txt).argmax(1).__eq__(views.owner).mean()) for b in np.linspace(0, 1, 11)]
    return float(np.linspace(0, 1, 11)[int(np.argmax(acc))])


def candidates(object_group: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per map (group) its objects as one padded row: (cand (G, K) object indices, pad (G, K) True past the map's
    objects, pos (N,) each object's place in its map's row), K the largest map. Scoring a view against its row
    instead of every corpus object under a mask is the same loss (a masked logit's exp is 0) at a cost that does not
    grow with the corpus."""
    groups = np.unique(object_group)
    if not np.array_equal(groups, np.arange(len(groups))):
        raise ValueError("views: object groups must be 0..G-1")
    members = [np.flatnonzero(object_group == g) for g in groups]
    k = max(len(m) for m in members)
    cand = np.zeros((len(groups), k), np.int64)
    pad = np.ones((len(groups), k), bool)
    pos = np.zeros(len(object_group), np.int64)
    for g, m in enumerate(members):
        cand[g, :len(m)], pad[g, :len(m)] = m, False
        pos[m] = np.arange(len(m))
    return cand, pad, pos


def _split(n: int, holdout: float, owner: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Held-out views: `holdout` of each object's views (at least one kept for training where it has two)."""
    train, held = [], []
    for i in np.unique(owner):
        idx = np.flatnonzero(owner == i)
        idx = idx[rng.permutation(len(idx))]
        k = int(np.floor(holdout * len(idx))) if len(idx) > 1 else 0
        held += list(idx[:k])
        train += list(idx[k:])
    return np.sort(np.array(train, int)), np.sort(np.array(held, int))


class _Model:
    """G (linear, from the PCA start) and θ, with the loss of the module docstring (torch)."""

    def __init__(self, features, text, views: ViewSet, dims, cfg: SSR2Config, W0, b0, kinds=None):
        import torch
        import torch.nn.functional as F

        self.torch, self.F, self.cfg, self.dims = torch, F, cfg, tuple(dims)
        self.W = torch.tensor(W0, requires_grad=True)
        self.b = torch.tensor(b0, requires_grad=True)
        self.theta = torch.zeros(len(dims), requires_grad=True)
        # a cross-kind fit (kind_start): b is (K, c_max), one offset per kind; each object and view takes its kind's
        self.kind = None if kinds is None else torch.from_numpy(np.asarray(kinds, np.int64))
        if (self.kind is None) != (self.b.ndim == 1):
            raise ValueError("ssr2: a per-kind bias (K, c) needs the objects' kinds, and kinds need one")
        self.kind_weight = None  # per kind: V / (K V_k), so that each kind's views sum to the same weight
        if self.kind is not None and cfg.kind_balance:
            counts = np.bincount(np.asarray(kinds)[views.owner], minlength=len(b0)).astype(np.float64)
            self.kind_weight = torch.from_numpy(len(views) / (len(counts) * np.maximum(counts, 1))).float()
        self.z = torch.from_numpy(np.ascontiguousarray(features, np.float32))
        self.t = F.normalize(torch.from_numpy(np.ascontiguousarray(text, np.float32)), dim=-1)
        self.opt = torch.optim.Adam([{"params": [self.W, self.b]}, {"params": [self.theta], "lr": cfg.share_lr}], lr=cfg.lr)
        self.views = views
        allv = torch.from_numpy(np.ascontiguousarray(views.features, np.float32))
        self.view_sum = torch.zeros_like(self.z).index_add_(0, torch.from_numpy(views.owner.astype(np.int64)), allv)
        self.cand = self.pad = self.pos = self.view_tt = None
        if views.group is not None:  # a corpus: each view is scored against its own map's objects only
            self.cand, self.pad, self.pos = (torch.from_numpy(a) for a in candidates(views.object_group))
            self.members = [row[~p] for row, p in zip(self.cand, self.pad)]
            # the caption part of each view's match with its candidates is fixed: once, map by map (V, K)
            tv = F.normalize(torch.from_numpy(np.ascontiguousarray(views.text, np.float32)), dim=-1)
            self.view_tt = torch.zeros(len(views), self.cand.shape[1])
            for g in np.unique(views.group):
                at = torch.from_numpy(np.flatnonzero(views.group == g))
                self.view_tt[at] = tv[at] @ self.t[self.cand[g]].T
        self.teacher = None
        if cfg.target in ("fused", "both"):
            zn = F.normalize(self.z, dim=-1)
            beta = teacher_weight(features, text, views)
            t = (1 - beta) * zn @ zn.T + beta * self.t @ self.t.T
            self.eye = torch.eye(len(self.z), dtype=torch.bool)
            self.teacher = F.log_softmax((t / cfg.tau).masked_fill(self.eye, -1e9), -1)

    def _tensors(self, idx: np.ndarray):
        """A batch of views: (features, their captions' similarity to each candidate object's caption (B, K), the
        target (the owner's place among the candidates), leave-one-out owner features, the batch's runs of one map's
        views [(start, end, map)] and the padding of their candidate rows (B, K); for one map the last two are None:
        every object is a candidate, K = N, the target is the owner)."""
        torch, F = self.torch, self.F
        v = self.views
        if self.cand is not None:  # map by map (one score block per map in `logits`); the loss is a mean: order-free
            idx = np.asarray(idx)[np.argsort(v.group[idx], kind="stable")]
        zv = torch.from_numpy(np.ascontiguousarray(v.features[idx], np.float32))
        o = torch.from_numpy(v.owner[idx].astype(np.int64))
        segs = pad = None
        target = o
        if self.cand is None:  # the caption part of every match: fixed, computed once per batch
            tt = F.normalize(torch.from_numpy(np.ascontiguousarray(v.text[idx], np.float32)), dim=-1) @ self.t.T
        else:
            g = v.group[idx]
            cut = np.flatnonzero(np.diff(g)) + 1
            segs = [(int(a), int(e), int(g[a])) for a, e in zip(np.r_[0, cut], np.r_[cut, len(g)])]
            pad, target = self.pad[torch.from_numpy(g.astype(np.int64))], self.pos[o]
            tt = self.view_tt[torch.from_numpy(np.asarray(idx, np.int64))]
        loo = None
        if self.cfg.leave_one_out:  # the owner's fused feature without this view: the kept views' sum minus it
            rest = self.view_sum[o] - zv
            ok = rest.norm(dim=-1) > 1e-6  # an object with one kept view: compare with its map feature
            loo = torch.where(ok[:, None], F.normalize(rest, dim=-1), self.z[o])
        vk = None if self.kind is None else self.kind[o]
        return zv, tt, target, loo, segs, pad, vk

    def _bias(self, kind):
        """The bias of rows of these kinds (None: the one bias of a fit within one kind)."""
        return self.b if kind is None else self.b[kind]

    def projections(self, batch):
        """G of the batch's views, of every object and of the leave-one-out features at the largest size, once for
        all sizes (a corpus batch: the objects of every map are projected; each size takes its prefix)."""
        zv, loo, vk = batch[0], batch[3], batch[6]
        bv = self._bias(vk)  # a leave-one-out feature is of the view's own object: the view's kind
        return (zv @ self.W.T + bv, self.z @ self.W.T + self._bias(self.kind), None if loo is None else loo @ self.W.T + bv)

    def logits(self, zv, tt, target, loo, segs, pad, vk, k: int, c: int, proj=None):
        """(B, K) q_c(v) · m_c(i) / τ = ((1 − w_c) cos(G(f_v)[:c], G(F_i)[:c]) + w_c cos(t_v, T_i)) / τ over the view's
        candidate objects, its own object leave-one-out. `proj`: `projections(batch)`, shared by the sizes (None:
        projected here, as one map's fit always has been)."""
        torch, F = self.torch, self.F
        w = torch.sigmoid(self.theta[k])
        pv, pz, pl = proj if proj is not None else self.projections((zv, tt, target, loo, segs, pad, vk))
        nq = F.normalize(pv[:, :c], dim=-1)
        mz = F.normalize(pz[:, :c], dim=-1)
        if segs is None:
            img = nq @ mz.T
        else:  # one block per map, padded to the longest map's K
            k_max = pad.shape[1]
            img = torch.cat([F.pad(nq[a:e] @ mz[self.members[g]].T, (0, k_max - len(self.members[g])))
                             for a, e, g in segs], 0)
        out = (1 - w) * img + w * tt
        if loo is not None:
            own = (nq * F.normalize(pl[:, :c], dim=-1)).sum(-1, keepdim=True)
            out = out.scatter(1, target[:, None], (1 - w) * own + w * tt.gather(1, target[:, None]))
        if pad is not None:
            out = out.masked_fill(pad, -1e9)
        return out / self.cfg.tau

    def _fused_kl(self, k: int, c: int):
        torch, F = self.torch, self.F
        w = torch.sigmoid(self.theta[k])
        m = torch.cat([torch.sqrt(1 - w) * F.normalize((self.z @ self.W.T + self._bias(self.kind))[:, :c], dim=-1), torch.sqrt(w) * self.t], -1)
        log_q = F.log_softmax((m @ m.T / self.cfg.tau).masked_fill(self.eye, -1e9), -1)
        return F.kl_div(log_q, self.teacher, log_target=True, reduction="batchmean")

    def step(self, batch, gen=None) -> float:
        """One optimiser step on a batch of views (`gen`: the torch generator of the view noise)."""
        F, target, torch = self.F, self.cfg.target, self.torch
        if self.cfg.noise > 0:
            zv = batch[0]
            eps = torch.randn(zv.shape, generator=gen)
            batch = (zv + self.cfg.noise * zv.norm(dim=-1, keepdim=True) * eps / np.sqrt(zv.shape[1]),) + tuple(batch[1:])
        loss = 0.0
        proj = self.projections(batch) if batch[4] is not None and target != "fused" else None
        for k, c in enumerate(self.dims):
            if target in ("views", "both"):
                logits = self.logits(*batch, k, c, proj)
                loss = loss + (F.cross_entropy(logits, batch[2]) if self.kind_weight is None else
                               self._mean(F.cross_entropy(logits, batch[2], reduction="none"), batch[6]))
            if target in ("fused", "both"):
                loss = loss + self._fused_kl(k, c)
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        return float(loss.item())

    def held_r1(self, batch) -> float:
        """Mean over sizes of the held-out views' recall@1 against the map (leave-one-out)."""
        with self.torch.no_grad():
            proj = self.projections(batch) if batch[4] is not None else None
            return float(np.mean([self._mean((self.logits(*batch, k, c, proj).argmax(1) == batch[2]).float(), batch[6]).item()
                                  for k, c in enumerate(self.dims)]))

    def _mean(self, x, vk):
        """The mean of a per-view quantity; kind-balanced (`SSR2Config.kind_balance`) where the fit has kinds."""
        if self.kind_weight is None:
            return x.mean()  # (the unweighted loss keeps cross_entropy's own mean: the same bits as before)
        w = self.kind_weight[vk]
        return (x * w).sum() / w.sum()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (self.W.detach().numpy().copy(), self.b.detach().numpy().copy(), self.theta.detach().numpy().copy())


class SSR2Trainer:
    """One node's ssr2 training: the held-out split, the model from a start (W0, b0), one epoch at a time. Shared
    by the centralized fit (train_ssr2) and SSR-FL's ssr2 nodes (federated.fit_ssr2_federated): the same draws for
    the same seed, so one node alone trains as the centralized fit does."""

    def __init__(self, features, text_emb, views: ViewSet, dims, cfg: SSR2Config, seed: int, W0, b0, kinds=None):
        import torch

        self.cfg = cfg
        self.train, self.held = _split(len(views), cfg.holdout, views.owner, np.random.default_rng(seed))
        self.model = _Model(features, text_emb, views, dims, cfg, W0, b0, kinds)
        self.rng = np.random.default_rng([seed, 1])
        self.gen = torch.Generator().manual_seed(seed)
        self.steps = max(1, int(np.ceil(len(self.train) / cfg.batch)))
        self._tb = self.model._tensors(self.train) if self.steps == 1 else None  # one map: the same full batch
        self.held_views = len(self.held) if len(self.held) else len(self.train)
        self._hb = self.model._tensors(self.held if len(self.held) else self.train)

    def epoch(self) -> None:
        m = self.model
        if self._tb is not None:
            m.step(self._tb, self.gen)
            return
        order = self.train[self.rng.permutation(len(self.train))]
        for s in range(self.steps):
            m.step(m._tensors(np.sort(order[s * self.cfg.batch:(s + 1) * self.cfg.batch])), self.gen)

    def held_r1(self) -> float:
        return self.model.held_r1(self._hb)

    def tensors(self) -> list:
        """The trained tensors (G's weight and bias, θ), in place: what a federated node averages."""
        m = self.model
        return [m.W, m.b, m.theta]


def train_ssr2(features: np.ndarray, text_emb: np.ndarray, views: ViewSet | None, dims: tuple[int, ...],
               cfg: SSR2Config = SSR2Config(), seed: int = 0, progress=None,
               kinds: np.ndarray | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Fit ssr2 for the nested sizes `dims`: unit features (N, D), caption embeddings (N, T), the map's views ->
    (params {"s2.weight", "s2.bias", "s2.share"}, provenance {"trained_on", "epoch", "held_r1_start",
    "held_r1", "views"}). Deterministic for a seed (full-batch steps; the split drawn from `seed`).
    kinds (N,): each object's kind 0..K-1 for a cross-kind fit from `kind_start`; "s2.bias" is then (K, c_max),
    one offset per kind (methods.fit_kinds makes one codec of each)."""
    dims = tuple(sorted(dims))
    W0, b0 = pca_start(features, max(dims)) if kinds is None else kind_start(features, kinds, max(dims))
    if views is None or len(views) == 0 or cfg.epochs == 0:
        return start_params(W0, b0, dims), {"trained_on": "none: no views, the PCA start", "epoch": 0, "views": 0}
    import torch

    with torch.random.fork_rng():
        torch.manual_seed(seed)
        t = SSR2Trainer(features, text_emb, views, dims, cfg, seed, W0, b0, kinds)
        best_r1, best, best_epoch = t.held_r1(), t.model.state(), 0
        start_r1 = best_r1
        for epoch in range(1, cfg.epochs + 1):
            t.epoch()
            if epoch % cfg.check_every == 0 or epoch == cfg.epochs:
                r1 = t.held_r1()
                if r1 > best_r1:
                    best_r1, best, best_epoch = r1, t.model.state(), epoch
            if progress:
                progress(epoch, cfg.epochs)
    return trained_params(best), {"trained_on": "views", "epoch": best_epoch, "held_r1_start": round(start_r1, 4),
                                  "held_r1": round(best_r1, 4), "views": len(views), "held_out": int(len(t.held))}


def start_params(W0: np.ndarray, b0: np.ndarray, dims) -> dict[str, np.ndarray]:
    """The PCA start as parameters (every size's caption share 0.5): ssr2 untrained is pca-image+llmzip."""
    return {"s2.weight": W0, "s2.bias": b0, "s2.share": np.full(len(dims), 0.5, np.float32)}


def trained_params(state: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
    W, b, theta = state
    return {"s2.weight": W.astype(np.float32), "s2.bias": b.astype(np.float32), "s2.share": shares_of(theta)}


def project(params: dict[str, np.ndarray], features: np.ndarray, c: int) -> np.ndarray:
    return (features @ params["s2.weight"][:c].T + params["s2.bias"][:c]).astype(np.float32)


def share_for(params: dict[str, np.ndarray], dims: tuple[int, ...], c: int) -> float:
    """The learned caption share at size c: that of the smallest fitted size ≥ c (a prefix between two fitted
    sizes uses the larger one's), the largest's beyond them."""
    share = params["s2.share"]
    dims = tuple(sorted(dims))
    k = next((i for i, d in enumerate(dims) if d >= c), len(dims) - 1)
    return float(share[k])
