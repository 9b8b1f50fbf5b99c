"""A byte budget instead of a dims knob: each object of a map gets its own size (a prefix length of a nested
method's vector, or none) and its caption or not, chosen to maximise a stated proxy of localization value under
a byte budget (DESIGN §9, `compress --budget`).

Options. For a nested vector codec fitted at sizes D: every (c, caption) with c in D, caption stored or not when
the method stores captions, and (0, caption), the caption alone. An option's cost is what the object's record
then holds beyond its geometry: 1 byte naming the size, the vector's bytes at c (entropy-coded: its own length)
and, with the caption, its caption stream.

Value. The proxy of an object i at option o is the probability that an observation of i is associated with i
(the filter's association softmax at its temperature τ) when i is stored at o and every other object j at o_j:

    p_i(o) = E[ e^{s_ii(o)/τ} / (e^{s_ii(o)/τ} + Σ_{j≠i} e^{s_ij(o_j)/τ}) ],   s = query(observation of i) · stored(j)

Where the others are is itself the allocation's output, so the allocator (`allocate_consistent`) starts from an
assumption and re-values against its own allocations: "uniform" values each option as in a map stored uniformly
at it (o_j = o: a look-alike group whose members share one caption gains nothing from storing it, and objects
whose images are identical gain from captions that differ), "richest" puts every other object at the richest
option (the first budgets' proxy: there an object's partner already looks told apart by its own caption, so a
caption that would separate the two looks worthless), "both" runs each and keeps the allocation whose realised
value (each object at its choice, the others at theirs) is highest.

with the stored vector decoded as the robot decodes it (quantized). The observations of i (`option_values`):

* "views" — the map's own single views of i (the detections the mapper fused into it, each with its own feature
  and caption: what a robot's later views look like, noise and all), p_i the mean over them; an object without
  a kept view is observed by its fused feature;
* "fused" — its own fused feature and caption embedding, optionally perturbed as a noisier view would be:
  unit(x + σ·‖x‖·ε/√D), ε ~ N(0, I), averaged over `draws` draws (an explicit generator; `ObservationNoise`,
  σ = 0 chosen on validation rooms by R@1 among synthetic perturbations).

An object's value is p_i(o) ("p") or log p_i(o), floored at LOGP_FLOOR ("logp": the information a view gives
the filter about which object it saw — concave in p, so raising an ambiguous object from p = 0.01 to 0.05 is
worth as much as raising one from 0.2 to 1, and the bytes spread over many objects instead of buying the largest
size for a few). The default, views + logp ("auto:logp" in `compress_map`: views where the map kept them), was
chosen on validation streets by global-mode success and on validation rooms by R@1 (README, "Byte budgets"): the
fused feature observed noise-free rates a street object's 4-dim vector as telling it apart when its real views
do not, and the probability value put nearly every object at 4 or 32 dims. A unique object keeps p ≈ 1 at any
size, so it gets the cheapest option; an object with look-alikes gains from every dimension or caption that
tells it apart; one that no size tells apart gains nothing and gets the cheapest. Each object's value is weighted
by how often it was detected while mapping (how often a robot will see it). The allocation maximises Σ w_i v_i(o_i)
under Σ cost_i(o_i) ≤ budget: a multiple-choice knapsack, solved by the greedy on each object's upper convex
hull (value against cost) and then by filling what is left with the best single upgrades that fit.

Match vectors of a mixed map. Objects stored at different sizes are compared as a uniform map of each object's
size would compare them, in one dot product, and put on one scale: the match space has one block per (size,
caption) option in use and an offset column; an object's row fills only its own block — [a·n(v[:c]) ⊕ b·n(t)]
with the codec's (a, b) when the caption is stored, n(v[:c]) alone without, n(t) alone for the caption alone —
divided by σ_o, with −μ_o/σ_o in the offset column, and a live observation fills every block and 1 in the offset.
So an observation's similarity to an object stored at o is (s − μ_o)/σ_o, with (μ_o, σ_o) the mean and std of the
off-diagonal similarities of the whole map stored uniformly at o (computed by the encoder, stored in the header):
without it, a size whose similarities run higher (the caption alone: an identical caption scores 1 whatever the
image says) would draw every association. The value proxy uses the same standardized similarities.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from ssrloc.core.errors import ContainerError, UsageError
from ssrloc.core.geometry import unit_rows

from .methods import METHODS
from .ssr import image_text_weights
from .ssr2 import ViewSet

TAG_BYTES = 1  # the size index at the start of a budgeted record's vector field


@dataclass(frozen=True)
class Option:
    dims: int  # 0: no vector
    caption: bool

    @property
    def label(self) -> str:
        if self.dims == 0:
            return "caption"
        return f"{self.dims}+caption" if self.caption else str(self.dims)


def scales_to_json(scales: dict[Option, tuple[float, float]]) -> list[list]:
    return [[o.dims, int(o.caption), mu, sd] for o, (mu, sd) in sorted(scales.items(), key=lambda kv: (kv[0].dims, kv[0].caption))]


def scales_from_json(items, what: str) -> dict[Option, tuple[float, float]]:
    """The header's scales -> {option: (μ, σ)}; ContainerError naming the file when malformed."""
    out = {}
    try:
        for d, cap, mu, sd in items:
            if not (isinstance(d, int) and cap in (0, 1) and np.isfinite(mu) and np.isfinite(sd) and sd > 0):
                raise ValueError
            out[Option(d, bool(cap))] = (float(mu), float(sd))
    except (TypeError, ValueError):
        raise ContainerError(f"{what}: header budget scales are not [dims, caption, mean, std > 0] rows") from None
    return out


def options_for(sizes, uses_caption: bool) -> list[Option]:
    """Every option of a nested codec at fitted `sizes`, cheapest first in dims."""
    sizes = sorted(int(c) for c in sizes)
    out = [Option(0, True)] if uses_caption else []
    for c in sizes:
        out += [Option(c, False)] + ([Option(c, True)] if uses_caption else [])
    return out


def check_budget(method, budget: float | None, budget_total: float | None) -> None:
    """The budget arguments, before any work: one of them, positive, for a nested vector method."""
    if budget is not None and budget_total is not None:
        raise UsageError("give `budget` (bytes per object) or `budget_total` (bytes per map), not both", param="budget")
    b, name = (budget, "budget") if budget is not None else (budget_total, "budget_total")
    if b is None:
        return
    if isinstance(b, bool) or not isinstance(b, (int, float)) or not np.isfinite(b) or b <= 0:
        raise UsageError(f"must be a positive number of bytes, got {b!r}", param=name)
    if not method.budgetable:
        ok = ", ".join(n for n, m in METHODS.items() if m.budgetable)
        raise UsageError(f"{method.name} fits one model per size; a budget chooses each object's size among the "
                         f"prefixes of a nested method ({ok})", param=name)


# ---------------------------------------------------------------- match vectors of a mixed map
def blocks(choices: list[Option], text_dim: int | None) -> list[tuple[Option, int, int]]:
    """The match space of a map whose objects are stored at `choices`: (option, start, width) per block, in a
    fixed order (options sorted by dims, then caption). Each captioned size c has its own text block, keyed
    `text_key(c)` (its caption weight may be its own: ssr2 learns one per size), the caption alone has its own
    (Option(0, True)); then the offset column."""
    used = sorted(set(choices), key=lambda o: (o.dims, o.caption))
    out, at = [], 0
    for o in used:
        if o.dims:
            out.append((o, at, o.dims)); at += o.dims
    for o in used:
        if o.dims and o.caption:
            out.append((text_key(o.dims), at, text_dim)); at += text_dim
    if Option(0, True) in used:
        out.append((Option(0, True), at, text_dim)); at += text_dim
    out.append((OFFSET, at, 1))
    return out


def text_key(c: int) -> Option:
    """The layout key of size c's text block (negative dims with a caption; the offset column has none)."""
    return Option(-c, True)


def _weights(codec, c: int) -> tuple[float, float]:
    """(a, b) of the match vector [a n(v[:c]) ⊕ b n(t)] at size c."""
    return image_text_weights(codec.text_weight_for(c)) if codec.method.uses_caption else (1.0, 0.0)


OFFSET = Option(-2, False)  # the offset column's key in a layout


def _width(layout) -> int:
    return sum(w for _, _, w in layout)


def map_rows(codec, choices: list[Option], vectors: list[np.ndarray | None], text_emb: np.ndarray | None,
             layout, scales: dict[Option, tuple[float, float]] | None) -> np.ndarray:
    """(N, M) match rows of the stored objects: each fills its own option's block, standardized by its option's
    (μ, σ) from `scales` (None: unstandardized, for computing the scales) (module docstring)."""
    at = {o: (s, w) for o, s, w in layout}
    ab = {o.dims: _weights(codec, o.dims) for o in set(choices) if o.dims}
    out = np.zeros((len(choices), _width(layout)), np.float64)
    for i, (o, v) in enumerate(zip(choices, vectors)):
        a, b = ab.get(o.dims, (1.0, 0.0))
        if o.dims:
            s, w = at[o]
            out[i, s:s + w] = (a if o.caption else 1.0) * unit_rows(np.asarray(v, np.float32)[None])[0]
        if o.caption:
            s, w = at[text_key(o.dims)] if o.dims else at[Option(0, True)]
            out[i, s:s + w] = (b if o.dims else 1.0) * unit_rows(np.asarray(text_emb[i], np.float32)[None])[0]
        if scales is not None:
            mu, sigma = scales[o]
            out[i] /= sigma
            out[i, at[OFFSET][0]] = -mu / sigma
    return out.astype(np.float32)


def option_scales(codec, options: list[Option], decoded: dict[int, np.ndarray], text_emb: np.ndarray | None,
                  text_dim: int | None) -> dict[Option, tuple[float, float]]:
    """(μ_o, σ_o) of every option: the off-diagonal similarities of the map stored uniformly at o."""
    out = {}
    n = len(decoded[0])
    for o in options:
        layout = blocks([o], text_dim)
        x = map_rows(codec, [o] * n, list(decoded[o.dims]) if o.dims else [None] * n, text_emb, layout, None)
        s = (x @ x.T)[np.triu_indices(n, 1)]
        sd = float(s.std()) if len(s) > 1 else 0.0
        out[o] = (float(s.mean()) if len(s) else 0.0, sd if sd > 1e-6 else 1.0)
    return out


def query_rows(codec, features: np.ndarray, caption_emb: np.ndarray | None, layout) -> np.ndarray:
    """(K, M) match vectors of live observations: every block filled, each as a uniform map of its option
    would fill it."""
    out = np.zeros((len(features), _width(layout)), np.float32)
    proj = {}
    for o, s, w in layout:
        if o.dims > 0:
            if o.dims not in proj:
                proj[o.dims] = unit_rows(codec.project(features, caption_emb, o.dims))
            out[:, s:s + w] = (_weights(codec, o.dims)[0] if o.caption else 1.0) * proj[o.dims]
        elif o == OFFSET:
            out[:, s] = 1.0
        else:
            if caption_emb is None:
                raise UsageError(f"{codec.name} matches on captions: pass their embeddings", param="caption_emb")
            out[:, s:s + w] = (_weights(codec, -o.dims)[1] if o.dims < 0 else 1.0) * unit_rows(np.asarray(caption_emb, np.float32))
    return out


# ---------------------------------------------------------------- the value proxy and the allocation
@dataclass(frozen=True)
class ObservationNoise:
    """How far a simulated view's feature and caption embedding lie from the map's fused ones, relative, for the
    "fused" observations (module docstring). Chosen on validation rooms (seeds 100, 101; `python benchmarks/budget_noise.py --scenes V100 V101
    --budgets 16,24 --grid 0:0,0.25:0.25,0.5:0.5,1:1,0.5:1,1:0.5`, pca-image+llmzip): mean R@1 over the two
    budgets 0.171 at σ = 0 (0:0), 0.167 at 0.25, 0.150–0.160 at 0.5–1 — noise-free views rank the options
    best, so the default is 0 (the noise stays a knob for sensors whose views differ more)."""

    image: float = 0.0
    text: float = 0.0
    draws: int = 4


VALUE_KINDS = ("p", "logp")  # what an object's option is worth: its association probability, or its log
LOGP_FLOOR = float(np.log(1e-4))  # log p below this counts as this (a view no size tells apart is worth as little)


def _perturb(x: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if sigma == 0:
        return x
    scale = sigma * np.linalg.norm(x, axis=1, keepdims=True) / np.sqrt(x.shape[1])
    return x + scale * rng.standard_normal(x.shape)


def option_values(codec, options: list[Option], features: np.ndarray, text_emb: np.ndarray | None,
                  decoded: dict[int, np.ndarray], weights: np.ndarray, tau: float,
                  scales: dict[Option, tuple[float, float]], noise: ObservationNoise,
                  rng: np.random.Generator, others: list[Option] | str | None = None,
                  views: ViewSet | None = None, value: str = "p") -> np.ndarray:
    """(N, K) w_i · p_i(o) of the module docstring, on standardized similarities. decoded[c]: the (N, c) vectors
    as the robot decodes them; tau: the association temperature of standardized similarities; others: the option
    every other object is stored at (None: at the option valued, as in a map stored uniformly at it; "richest":
    every other object at the richest option, the proxy of the first budgets, kept for comparison). views: the
    map's single views as the observations (ssr2's ViewSet; its text unused without `text_emb`; each object's value
    the mean over its views, an object without a view observed by its fused feature; `noise` then unused), None:
    each object's fused feature, perturbed by `noise`. value: "p" (the association probability) or "logp"
    (its log, floored at LOGP_FLOOR: the information a view gives the filter, concave in p)."""
    if value not in VALUE_KINDS:
        raise UsageError(f"{value!r} is not a value kind ({', '.join(VALUE_KINDS)})", param="value")
    n = len(features)
    if isinstance(others, str):
        if others != "richest":
            raise UsageError(f"{others!r} is not a value proxy (None, 'richest' or a list of options)", param="others")
        others = [max(options, key=lambda o: (o.dims, o.caption))] * n
    layout = blocks(options, None if text_emb is None else text_emb.shape[1])
    rows = [map_rows(codec, [o] * n, list(decoded[o.dims]) if o.dims else [None] * n, text_emb, layout, scales)
            for o in options]
    base = None if others is None else \
        map_rows(codec, others, [decoded[o.dims][i] if o.dims else None for i, o in enumerate(others)], text_emb,
                 layout, scales)
    if views is not None:
        seen = np.zeros(n, bool)
        seen[views.owner] = True
        blind = np.flatnonzero(~seen)  # objects without a view: their fused feature stands for one
        f = np.concatenate([views.features, features[blind]]).astype(np.float32)
        t = None if text_emb is None else np.concatenate([views.text, text_emb[blind]]).astype(np.float32)
        owner = np.concatenate([views.owner, blind]).astype(np.int64)
        per = [(unit_rows(f), None if t is None else unit_rows(t))]
    else:
        draws = noise.draws if (noise.image or noise.text) else 1
        owner = np.arange(n)
        per = [(unit_rows(_perturb(features, noise.image, rng).astype(np.float32)),
                None if text_emb is None else unit_rows(_perturb(text_emb, noise.text, rng).astype(np.float32)))
               for _ in range(draws)]
    count = np.bincount(owner, minlength=n).astype(float) * len(per)
    out = np.zeros((n, len(options)))
    rows_v = np.arange(len(owner))
    for f, t in per:
        q = query_rows(codec, f, t, layout)  # (V, M): observations of their owners
        for k in range(len(options)):
            off = (q @ (rows[k] if base is None else base).T) / tau  # against every other object
            off[rows_v, owner] = -np.inf
            own = np.einsum("ij,ij->i", q, rows[k][owner]) / tau  # s_ii(o) / τ
            m = np.maximum(off.max(1), own)
            mine, rest = np.exp(own - m), np.exp(off - m[:, None]).sum(1)
            got = mine / (mine + rest) if value == "p" else np.maximum(own - m - np.log(mine + rest), LOGP_FLOOR)
            np.add.at(out[:, k], owner, got)
    return out / count[:, None] * weights[:, None]


def allocate(costs: np.ndarray, values: np.ndarray, total: float) -> np.ndarray:
    """Per object the option index maximising Σ values[i, o_i] under Σ costs[i, o_i] ≤ total (module docstring).
    costs, values: (N, K). UsageError when even the cheapest options exceed the budget."""
    n, k = costs.shape
    choice = np.array([min(range(k), key=lambda j: (costs[i, j], -values[i, j])) for i in range(n)])
    spent = float(costs[np.arange(n), choice].sum())
    if spent > total + 1e-9:
        raise UsageError(f"{total:.0f} bytes cannot hold {n} objects: the cheapest option of each needs {spent:.0f} "
                         f"({spent / n:.2f} bytes per object)", param="budget")
    hulls = []  # per object: its upper convex hull from the cheapest option, as option indices
    for i in range(n):
        pts = sorted(range(k), key=lambda j: (costs[i, j], -values[i, j]))
        hull = [choice[i]]
        for j in pts:
            if costs[i, j] <= costs[i, hull[-1]] or values[i, j] <= values[i, hull[-1]]:
                continue
            while len(hull) >= 2:
                a, b = hull[-2], hull[-1]
                # b lies under the segment a -> j: drop it
                if (values[i, b] - values[i, a]) * (costs[i, j] - costs[i, a]) <= \
                        (values[i, j] - values[i, a]) * (costs[i, b] - costs[i, a]):
                    hull.pop()
                else:
                    break
            hull.append(j)
        hulls.append(hull)
    heap = []

    def push(i: int, h: int):
        if h + 1 < len(hulls[i]):
            a, b = hulls[i][h], hulls[i][h + 1]
            heapq.heappush(heap, (-(values[i, b] - values[i, a]) / (costs[i, b] - costs[i, a]), i, h))

    for i in range(n):
        push(i, 0)
    while heap:
        _, i, h = heapq.heappop(heap)
        a, b = hulls[i][h], hulls[i][h + 1]
        if spent + costs[i, b] - costs[i, a] <= total + 1e-9:
            choice[i] = b
            spent += costs[i, b] - costs[i, a]
            push(i, h + 1)
    while True:  # what is left: the best single change of any object that fits and adds value
        gain = values - values[np.arange(n), choice][:, None]
        extra = costs - costs[np.arange(n), choice][:, None]
        gain[(extra > total - spent + 1e-9) | (gain <= 1e-12)] = -np.inf
        i, j = np.unravel_index(int(np.argmax(gain)), gain.shape)
        if not np.isfinite(gain[i, j]):
            return choice
        spent += float(extra[i, j])
        choice[i] = j


def allocate_consistent(costs: np.ndarray, value_of, total: float, rounds: int = 3,
                        starts=(None,)) -> tuple[np.ndarray, np.ndarray]:
    """`allocate` with values that depend on where the other objects are stored: value_of(others) -> (N, K) values
    of each object's options with every other object at `others` (option indices; None: each option valued as if
    the whole map were stored at it; "richest": the others at their richest option). From each start's values an
    allocation; each later round (up to `rounds` allocations per start) re-values the options against the previous
    allocation and allocates again. The allocation kept is the one whose realised value (each object at its
    choice, the others at theirs) is highest -> (choice, the values that produced it)."""
    if rounds == 1 and len(starts) == 1:  # one allocation: nothing to compare it with
        values = value_of(starts[0])
        return allocate(costs, values, total), values
    best = (-np.inf, None, None)
    for start in starts:
        values = value_of(start)
        choice = allocate(costs, values, total)
        for r in range(rounds):
            realised = value_of(choice)
            score = float(realised[np.arange(len(choice)), choice].sum())
            if score > best[0] + 1e-12:
                best = (score, choice, values)
            if r + 1 == rounds:
                break
            nxt = allocate(costs, realised, total)
            if np.array_equal(nxt, choice):
                break  # a fixed point: another round gives the same allocation
            choice, values = nxt, realised
    return best[1], best[2]


# ---------------------------------------------------------------- records
MAX_SIZES = 127  # a tag is (size index << 1) | caption stored


def pack_vector(option: Option, sizes: list[int], vector: bytes) -> bytes:
    """A budgeted record's vector field: its tag byte, then the vector's bytes at the option's size."""
    return bytes([(sizes.index(option.dims) << 1) | int(option.caption)]) + vector


def unpack_vector(blob: bytes, sizes: list[int], has_caption: bool, what: str) -> tuple[Option, bytes]:
    """A budgeted record's vector field -> (its option, the vector bytes); ContainerError naming the record."""
    if not blob:
        raise ContainerError(f"{what}: budgeted record has no size tag (corrupt)")
    index, cap = blob[0] >> 1, bool(blob[0] & 1)
    if index >= len(sizes):
        raise ContainerError(f"{what}: size tag {index} is not one of the container's {len(sizes)} sizes (corrupt)")
    o = Option(sizes[index], cap)
    if o.dims == 0 and (len(blob) > 1 or not cap):
        raise ContainerError(f"{what}: stores no vector but {'holds vector bytes' if len(blob) > 1 else 'no caption'} "
                             "(corrupt)")
    if cap != has_caption:
        raise ContainerError(f"{what}: its tag says the caption is {'stored' if cap else 'dropped'}, the record "
                             f"{'has none' if cap else 'holds one'} (corrupt)")
    return o, blob[1:]


def allocation_histogram(choices: list[Option]) -> dict[str, int]:
    """How many objects are stored at each option, cheapest label first."""
    out: dict[str, int] = {}
    for o in sorted(choices, key=lambda o: (o.dims, o.caption)):
        out[o.label] = out.get(o.label, 0) + 1
    return out
