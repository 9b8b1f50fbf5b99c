"""SSR-FL: SSR's G trained by federated averaging over a torch.distributed process group (gloo).

Each node holds its own objects (features and caption embeddings never leave it). Every round, each node
runs `local_epochs` epochs of the SSR loss on its own objects (the similarity loss within its own
mini-batches), then the nodes average G's weights, weighted by their object counts (FedAvg, McMahan et
al. 2017). What crosses the group goes through one `Channel`, which logs each named tensor: G's initial
weights (a broadcast from rank 0), the object counts, the averaged weights, the mean loss, the
quantization ranges (min / max of the projected vectors) and the provenance (map names, scene seeds).
The optimiser state stays on its node.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ssrloc.core.errors import FederatedError

from .methods import SSR, MapCodec, check_fit_args, level_histograms, set_priors, set_ranges, vector_ranges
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
    for c, (lo, hi) in vector_ranges(m, p, features, text_emb, dims).items():
        lo_t = channel.all_reduce(f"q.lo{c}", torch.from_numpy(lo.astype(np.float32)).clone(), op="min")
        hi_t = channel.all_reduce(f"q.hi{c}", torch.from_numpy(hi.astype(np.float32)).clone(), op="max")
        set_ranges(m, p, {c: (lo_t.numpy(), hi_t.numpy())})
    codec = MapCodec(m, dims, bits, features.shape[1], p, cfg.text_weight, vector_code=vector_code)
    if codec.entropy:  # the prior from the level histograms summed over the nodes
        hists = {c: channel.all_reduce(f"q.hist{c}", torch.from_numpy(h.astype(np.float64)).clone()).numpy().astype(np.int64)
                 for c, h in level_histograms(codec, features, text_emb).items()}
        set_priors(p, hists)
    return codec, {"objects": int(total), "rounds": rounds, "loss": history}
