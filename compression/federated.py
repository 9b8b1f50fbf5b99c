"""SSR-FL: SSR's G (and ssr2's) trained by federated averaging over a torch.distributed process group (gloo).

Each node holds its own objects (features and caption embeddings never leave it). Every round, each node
runs `local_epochs` epochs of the SSR loss on its own objects (the similarity loss within its own
mini-batches), then the nodes average G's weights, weighted by their object counts (FedAvg, McMahan et
al. 2017). What crosses the group goes through one `Channel`, which logs each named tensor: G's initial
weights (a broadcast from rank 0), the object counts, the averaged weights, the mean loss, the
quantization ranges (min / max of the projected vectors) and the provenance (map names, scene seeds).
The optimiser state stays on its node.

ssr2 (`fit_ssr2_federated`) trains the same way on each node's own views against its own maps' objects (a view is
only ever compared with its own map, so the loss is local by construction). Its PCA start needs the pooled
principal directions: each node sends its object count, feature sum and Σ x xᵀ (D × D, summed over the nodes, never
its rows), and every node decomposes the same pooled scatter matrix. (A node with fewer objects than feature
dimensions does reveal their span through its Σ x xᵀ, as any node's averaged weights reveal something of its data;
only the sum over the nodes is used.) The epoch kept is the best on the nodes' pooled held-out views (each node sends
its held-out R@1 and how many views it held out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ssrloc.core.errors import FederatedError
from ssrloc.core.geometry import unit_rows

from . import ssr2 as _ssr2
from .methods import SSR, SSR2, MapCodec, check_fit_args, level_histograms, set_priors, set_ranges, vector_ranges
from .pca import pca_from_moments
from .vectorcode import DEFAULT_CODE
from .ssr import SSRConfig, SSRTrainer


@dataclass
class Channel:
    """The only way tensors cross the process group. `log`: (name, shape, dtype) of everything sent."""

    rank: int
    world_size: int
    log: list[tuple[str, tuple[int, ...], str]] = field(default_factory=list)

    def _call(self, name: str, fn, *args, **kw):
        try:
            return fn(*args, **kw)
        except (RuntimeError, ConnectionError) as e:  # gloo: a peer closed the connection or timed out
            raise FederatedError(f"rank {self.rank}: lost the process group during {name!r} "
                                 f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'no message'})") from None

    def all_reduce(self, name: str, tensor, op: str = "sum"):
        import torch.distributed as dist

        self.log.append((name, tuple(tensor.shape), str(tensor.dtype)))
        ops = {"sum": dist.ReduceOp.SUM, "min": dist.ReduceOp.MIN, "max": dist.ReduceOp.MAX}
        self._call(name, dist.all_reduce, tensor, op=ops[op])
        return tensor

    def broadcast(self, name: str, tensor, src: int = 0):
        import torch.distributed as dist

        self.log.append((name, tuple(tensor.shape), str(tensor.dtype)))
        self._call(name, dist.broadcast, tensor, src=src)
        return tensor

    def all_gather_object(self, name: str, obj) -> list:
        """Small metadata (provenance); logged as an object of its JSON-able type."""
        import torch.distributed as dist

        self.log.append((name, (), type(obj).__name__))
        out = [None] * self.world_size
        self._call(name, dist.all_gather_object, out, obj)
        return out


def fit_ssr_federated(features: np.ndarray, text_emb: np.ndarray, dims, bits: int, channel: Channel,
                      cfg: SSRConfig = SSRConfig(), local_epochs: int = 1, seed: int = 0,
                      vector_code: str = DEFAULT_CODE, progress=None) -> tuple[MapCodec, dict]:
    """This node's part of SSR-FL. features (N, D) and text_emb (N, T) are the node's own objects.
    cfg.epochs epochs in all, averaged every `local_epochs`. -> (the same MapCodec on every node,
    {"objects": total objects, "rounds": rounds, "loss": per-round mean loss over the nodes})."""
    import torch
    from torch.nn.utils import parameters_to_vector, vector_to_parameters

    if local_epochs < 1:
        raise ValueError(f"local_epochs must be >= 1, got {local_epochs}")
    m, features, dims, bits = check_fit_args(SSR.name, features, text_emb, dims, bits)
    trainer = SSRTrainer(features, text_emb, dims, cfg, seed, data_seed=seed + 7919 * channel.rank)  # rank 0 draws as centralized training does
    params = list(trainer.model.parameters())
    with torch.no_grad():  # every node starts from rank 0's G
        vector_to_parameters(channel.broadcast("G initial weights", parameters_to_vector(params).detach().clone()), params)
    n_local = torch.tensor([float(len(features))], dtype=torch.float64)
    total = float(channel.all_reduce("object counts", n_local.clone())[0])
    share = len(features) / total
    rounds = math.ceil(cfg.epochs / local_epochs)
    history = []
    for r in range(rounds):
        loss = 0.0
        for _ in range(min(local_epochs, cfg.epochs - r * local_epochs)):
            loss = trainer.epoch()
        with torch.no_grad():
            w = parameters_to_vector(params).detach().to(torch.float64) * share
            vector_to_parameters(channel.all_reduce("G weights", w).to(torch.float32), params)
        history.append(float(channel.all_reduce("loss", torch.tensor([loss * share], dtype=torch.float64))[0]))
        if progress:
            progress(r + 1, rounds)
    state = trainer.state()
    p = {f"g.{k}": v.numpy() for k, v in state.items()}
    codec = _pooled_codec(m, dims, bits, features, text_emb, p, cfg.text_weight, vector_code, channel)
    return codec, {"objects": int(total), "rounds": rounds, "loss": history}


def _pooled_codec(m, dims, bits, features, text_emb, p: dict, text_weight: float, vector_code: str,
                  channel: Channel) -> MapCodec:
    """The codec of the averaged parameters `p`: quantization ranges reduced over the nodes' objects (min / max),
    and the entropy code's prior from their level histograms summed."""
    import torch

    for c, (lo, hi) in vector_ranges(m, p, features, text_emb, dims).items():
        lo_t = channel.all_reduce(f"q.lo{c}", torch.from_numpy(lo.astype(np.float32)).clone(), op="min")
        hi_t = channel.all_reduce(f"q.hi{c}", torch.from_numpy(hi.astype(np.float32)).clone(), op="max")
        set_ranges(m, p, {c: (lo_t.numpy(), hi_t.numpy())})
    codec = MapCodec(m, dims, bits, features.shape[1], p, text_weight, vector_code=vector_code)
    if codec.entropy:  # the prior from the level histograms summed over the nodes
        hists = {c: channel.all_reduce(f"q.hist{c}", torch.from_numpy(h.astype(np.float64)).clone()).numpy().astype(np.int64)
                 for c, h in level_histograms(codec, features, text_emb).items()}
        set_priors(p, hists)
    return codec


def fit_ssr2_federated(features: np.ndarray, text_emb: np.ndarray, views: "_ssr2.ViewSet | None", dims, bits: int,
                       channel: Channel, cfg: "_ssr2.SSR2Config | None" = None, local_epochs: int = 1, seed: int = 0,
                       vector_code: str = DEFAULT_CODE, progress=None) -> tuple[MapCodec, dict]:
    """This node's part of ssr2's SSR-FL (module docstring): features (N, D), text_emb (N, T) and views of the node's
    own maps. cfg.epochs epochs, the parameters averaged every `local_epochs` (weighted by training views); the
    state kept is the best on the pooled held-out views, the PCA start included. -> (the same MapCodec on every
    node, {"objects", "views", "rounds", "epoch", "held_r1_start", "held_r1"})."""
    import torch

    cfg = cfg or SSR2.config
    if local_epochs < 1:
        raise ValueError(f"local_epochs must be >= 1, got {local_epochs}")
    m, features, dims, bits = check_fit_args(SSR2.name, features, text_emb, dims, bits)
    f64 = torch.float64
    x = features.astype(np.float64)
    total = float(channel.all_reduce("object counts", torch.tensor([float(len(x))], dtype=f64))[0])
    s1 = channel.all_reduce("PCA feature sum", torch.from_numpy(x.sum(0)))
    s2 = channel.all_reduce("PCA second moments", torch.from_numpy(x.T @ x))
    W0, b0 = _ssr2.projection(*pca_from_moments(total, s1.numpy(), s2.numpy(), max(dims)))
    have = 0 if views is None or len(views) == 0 else 1
    trainer = None
    if have and cfg.epochs > 0:  # rank 0 draws as the centralized fit does
        views = replace(views, features=unit_rows(np.asarray(views.features, np.float32)))
        trainer = _ssr2.SSR2Trainer(features, text_emb, views, dims, cfg, seed + 7919 * channel.rank, W0, b0)
    n_train = len(trainer.train) if trainer else 0
    counts = channel.all_reduce("view counts", torch.tensor([float(n_train), float(len(views) if have else 0),
                                                             float(1 - have)], dtype=f64))
    views_total, all_views, missing = float(counts[0]), int(counts[1]), int(counts[2])
    if missing and cfg.epochs > 0:
        raise FederatedError(f"rank {channel.rank}: {missing} of {channel.world_size} nodes hold maps without views; "
                             f"ssr2 trains on the mapper's views (maps made with keep_views > 0)")
    info = {"objects": int(total), "views": all_views, "rounds": 0, "epoch": 0}
    if trainer is None or views_total == 0:
        p = _ssr2.start_params(W0, b0, dims)
        info["trained_on"] = "none: no views, the PCA start"
    else:
        share = n_train / views_total

        def pooled_r1() -> float:
            r = channel.all_reduce("held-out R@1", torch.tensor([trainer.held_r1() * trainer.held_views,
                                                                 float(trainer.held_views)], dtype=f64))
            return float(r[0] / r[1])

        best_r1, best, best_epoch = pooled_r1(), trainer.model.state(), 0
        start_r1, rounds, epoch = best_r1, math.ceil(cfg.epochs / local_epochs), 0
        with torch.random.fork_rng():
            for r in range(rounds):
                before = epoch
                for _ in range(min(local_epochs, cfg.epochs - epoch)):
                    trainer.epoch()
                    epoch += 1
                with torch.no_grad():
                    for name, t in zip(("s2.weight", "s2.bias", "s2.share"), trainer.tensors()):
                        t.copy_(channel.all_reduce(name, t.detach().to(f64) * share).to(t.dtype))
                if epoch // cfg.check_every > before // cfg.check_every or epoch == cfg.epochs:
                    r1 = pooled_r1()
                    if r1 > best_r1:
                        best_r1, best, best_epoch = r1, trainer.model.state(), epoch
                if progress:
                    progress(r + 1, rounds)
        p = _ssr2.trained_params(best)
        info.update(rounds=rounds, epoch=best_epoch, held_r1_start=round(start_r1, 4), held_r1=round(best_r1, 4),
                    trained_on="views")
    p["s2.fit"] = np.array([info["epoch"], info.get("held_r1_start", -1.0), info.get("held_r1", -1.0),
                            info["views"]], np.float32)
    return _pooled_codec(m, dims, bits, features, text_emb, p, m.text_weight(cfg), vector_code, channel), info
