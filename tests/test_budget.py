"""Byte budgets (compression/budget.py): each object at its own size, chosen under a budget; the mixed map's
similarities; the allocation; bad budgets and corrupt budgeted records."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from helpers import CLASSES, synthetic_map

from ssrloc.compression import decode_container, from_bytes, load_text_codec, to_bytes
from ssrloc.compression.budget import (LOGP_FLOOR, ObservationNoise, Option, allocate, allocate_consistent, blocks,
                                      map_rows, option_scales, option_values, options_for, query_rows, scales_from_json)
from ssrloc.compression.maps import budget_choices
from ssrloc.compression.ssr2 import SSR2Config, ViewSet
from ssrloc.core.errors import ContainerError, UsageError
from ssrloc.experiments.compress import compress_map, parse_budget_proxy
from ssrloc.mapping import MapObject, MapViews, ObjectMap

DIMS = [4, 8, 16]


def _decode(cont, text_embedder):
    return decode_container(cont, text_codec=load_text_codec("raw"), text_embedder=text_embedder)


def _budgeted(omap, budget, method="pca-image+llmzip", **kw):
    data, s = compress_map(object_map=omap, method=method, dims=DIMS, text_codec="raw", budget=budget, **kw)
    return data, s


def _uniform(omap, c, method="pca-image+llmzip", **kw):
    data, _ = compress_map(object_map=omap, method=method, dims=DIMS, text_codec="raw", **kw)
    return from_bytes(data).truncated(c)


def test_budgeted_container_round_trip_within_budget(rng, embedder):
    omap = synthetic_map(rng, 40, 0, captions=True)
    data, s = _budgeted(omap, 9.0, budget_noise=ObservationNoise(0.0, 0.0))  # noise-free views: a mix with captions
    cont = from_bytes(data)
    payload = sum(len(r.vector) + len(r.caption) for r in cont.records)
    assert payload <= 9.0 * len(omap) and s.payload_bytes_per_object == pytest.approx(payload / len(omap), abs=1e-3)
    assert to_bytes(cont.header, cont.params, cont.records) == data  # write -> read -> write is byte-exact
    choices, _ = budget_choices(cont)
    assert sum(s.allocation.values()) == len(omap) and len(set(choices)) >= 2  # a real mix, not one size for all
    assert any(o.caption for o in choices) and not all(o.caption for o in choices)
    dec = _decode(cont, text_embedder=embedder)
    # each object decodes to exactly what a uniform map at its size stores, its caption when kept
    uniform = {c: _decode(_uniform(omap, c), text_embedder=embedder) for c in DIMS}
    for i, o in enumerate(choices):
        assert dec.captions[i] == (omap.captions[i] if o.caption else "")
        if o.dims:
            np.testing.assert_array_equal(cont.codec().decode_vectors([budget_choices(cont)[1][i]], o.dims)[0],
                                          uniform[o.dims].vectors[i])
    with pytest.raises(UsageError) as e:
        cont.truncated(4)
    assert e.value.param == "dims"


@pytest.mark.parametrize("method", ["pca-image+llmzip", "ssr2"])
def test_mixed_map_similarity_is_each_objects_uniform_similarity_standardized(rng, embedder, method):
    omap = synthetic_map(rng, 30, 1, captions=True)
    if method == "ssr2":  # views to learn from: its caption share differs per size
        owner = np.repeat(np.arange(len(omap)), 4)
        vf = omap.features[owner] + 0.6 * rng.standard_normal((len(owner), omap.features.shape[1])).astype(np.float32)
        omap.views = MapViews((vf / np.linalg.norm(vf, axis=1, keepdims=True)).astype(np.float32), owner.astype(np.int32),
                              [omap.captions[i] for i in owner])
    kw = {"ssr2_cfg": SSR2Config(share_lr=0.05)} if method == "ssr2" else {}  # a share learned per size
    # the fused-feature probability proxy: it puts a captioned size in this mix
    cont = from_bytes(_budgeted(omap, 10.0 if method != "ssr2" else 14.0, method=method, budget_observe="fused",
                                budget_value="p", **kw)[0])
    dec = _decode(cont, text_embedder=embedder)
    choices, _ = budget_choices(cont)
    scales = scales_from_json(cont.header["budget"]["scales"], "test")
    qf = omap.features[:7] + 0.05 * rng.standard_normal((7, omap.features.shape[1])).astype(np.float32)
    qe = embedder.embed([f"a {CLASSES[k % 8]}" for k in range(7)])
    got = dec.query(qf, qe) @ dec.match.T
    uniform = {c: _decode(_uniform(omap, c, method, **kw), text_embedder=embedder) for c in DIMS}
    codec = cont.codec()
    if method == "ssr2":  # a captioned size whose learned share is not the header's one weight
        assert any(o.dims and o.caption and abs(codec.text_weight_for(o.dims) - codec.text_weight) > 0.1 for o in choices)
    for j, o in enumerate(choices):
        a2 = 1 - codec.text_weight_for(o.dims)
        if o.dims and o.caption:  # as a uniform map at that size compares them
            s = uniform[o.dims].query(qf, qe) @ uniform[o.dims].match[j]
        elif o.dims:  # the image part alone
            u = uniform[o.dims]
            s = (u.query(qf, qe)[:, :o.dims] @ u.match[j, :o.dims]) / a2
        else:  # the caption alone
            t = embedder.embed([omap.captions[j]])[0]
            s = (qe / np.linalg.norm(qe, axis=1, keepdims=True)) @ (t / np.linalg.norm(t))
        mu, sd = scales[o]
        np.testing.assert_allclose(got[:, j], (s - mu) / sd, atol=2e-4, err_msg=f"object {j} at {o.label}")


def _look_alike_map(rng, n_unique=12, n_alike=12, d=32):
    """Unique objects (own direction, own caption) and a row of near-identical chairs sharing one caption."""
    unique = rng.standard_normal((n_unique, d))
    chair = rng.standard_normal(d)
    alike = chair + 0.08 * rng.standard_normal((n_alike, d))
    feats = np.concatenate([unique, alike]).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    caps = [f"a {c} {k}" for k, c in zip(range(n_unique), itertools.cycle(["lamp", "vase", "plant", "rug"]))] \
        + ["a wooden chair"] * n_alike
    objs = [MapObject(i + 1, caps[i], rng.uniform(-5, 5, 3), rng.uniform(0.2, 1.0, 3), 3) for i in range(len(caps))]
    return ObjectMap(objs, feats, "sim", "sim")


def test_budget_goes_to_the_look_alikes(rng, embedder):
    omap = _look_alike_map(rng)
    # views as noisy as the chairs are apart: dimensions can still tell them apart
    cont = from_bytes(_budgeted(omap, 10.0, budget_noise=ObservationNoise(0.08, 0.08))[0])
    cost = np.array([len(r.vector) + len(r.caption) for r in cont.records])
    unique, alike = cost[:12], cost[12:]
    # a unique object is told apart by anything; a chair in a row of chairs needs every dimension it can get
    assert alike.mean() > unique.mean() + 0.5, (unique, alike)
    choices, _ = budget_choices(cont)
    assert np.mean([o.dims for o in choices[12:]]) > np.mean([o.dims for o in choices[:12]])


def test_where_nothing_helps_the_budget_goes_elsewhere(rng, embedder):
    """Views far noisier than the chairs are apart: no size tells one chair from the next, so the chairs get the
    cheapest option and the bytes go to the unique objects."""
    omap = _look_alike_map(rng)
    cont = from_bytes(_budgeted(omap, 10.0, budget_noise=ObservationNoise(1.0, 1.0))[0])
    cost = np.array([len(r.vector) + len(r.caption) for r in cont.records])
    assert cost[12:].max() == cost.min() and cost[:12].mean() > cost[12:].mean() + 2.0


def _with_views(omap, rng, noise_of, per=6):
    """`omap` with `per` single views of each object i: its feature + noise_of(i)·‖x‖·ε/√D, unit rows."""
    d = omap.features.shape[1]
    owner = np.repeat(np.arange(len(omap)), per)
    sig = np.array([noise_of(i) for i in owner])[:, None]
    v = omap.features[owner] + sig * rng.standard_normal((len(owner), d)) / np.sqrt(d)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return ObjectMap(omap.objects, omap.features, "sim", "sim",
                     views=MapViews(v.astype(np.float32), owner, [omap.captions[i] for i in owner]))


def _pairs_map(rng, pairs=12, d=32):
    """`pairs` pairs of objects, the members of a pair 0.7 apart around their own centre (captions empty)."""
    centre = rng.standard_normal((pairs, d))
    centre /= np.linalg.norm(centre, axis=1, keepdims=True)
    off = rng.standard_normal((pairs, d))
    off /= np.linalg.norm(off, axis=1, keepdims=True)
    feats = np.concatenate([centre + 0.35 * off, centre - 0.35 * off]).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    objs = [MapObject(i + 1, "", rng.uniform(-5, 5, 3), rng.uniform(0.2, 1.0, 3), 3) for i in range(2 * pairs)]
    return ObjectMap(objs, feats, "sim", "sim")


def test_views_proxy_values_what_a_robot_will_see(rng, embedder):
    """Twelve pairs, each pair's members equally far apart in their fused features; the robot's single views of
    the first six pairs are tight, those of the last six scatter far wider than the pairs are apart. Observed
    through the fused feature the twelve pairs are alike to the proxy; observed through the map's own views the
    budget buys dimensions for the pairs that dimensions tell apart, and not for those no size does."""
    omap = _with_views(_pairs_map(rng), rng, lambda i: 0.05 if i % 12 < 6 else 4.0)
    tight = np.arange(24) % 12 < 6
    for value in ("p", "logp"):
        costs = {}
        for observe in ("fused", "views", "auto"):
            cont = from_bytes(_budgeted(omap, 7.0, method="pca-image", budget_observe=observe, budget_value=value)[0])
            costs[observe] = np.array([len(r.vector) for r in cont.records])
        fused, views = costs["fused"], costs["views"]
        np.testing.assert_array_equal(costs["auto"], views)  # a map with views is observed through them
        gap = {k: v[tight].mean() - v[~tight].mean() for k, v in costs.items()}
        assert gap["views"] > 3.0 and np.mean(views[~tight] == views.min()) >= 0.9, (value, views)
        assert gap["views"] > gap["fused"] + 1.5, (value, fused, views)  # the fused feature cannot see the scatter
    with pytest.raises(UsageError) as e:  # a map that kept no views cannot be observed through them
        _budgeted(_pairs_map(rng), 7.0, method="pca-image", budget_observe="views")
    assert e.value.param == "budget_observe"


def test_value_kinds_and_observations_agree_where_they_must(rng, embedder):
    """One view per object equal to its fused feature gives the fused proxy's values exactly; the log value is the
    log of the probability, floored."""
    omap = _look_alike_map(rng)
    cont = _uniform(omap, 16, method="pca-image")
    codec = cont.codec()
    options = options_for(DIMS, False)
    full = codec.encode_vectors(omap.features, None, 16)
    decoded = {c: codec.decode_vectors([b[:c] for b in full], c) for c in DIMS}
    decoded[0] = np.zeros((len(omap), 0), np.float32)
    scales = option_scales(codec, options, decoded, None, None)
    args = (codec, options, omap.features, None, decoded, np.ones(len(omap)), 0.5, scales, ObservationNoise(0, 0),
            np.random.default_rng(0))
    p = option_values(*args)
    same = ViewSet(omap.features, np.zeros((len(omap), 0), np.float32), np.arange(len(omap)))
    np.testing.assert_allclose(option_values(*args, views=same), p, rtol=1e-12)
    np.testing.assert_allclose(option_values(*args, views=same, value="logp"), np.maximum(np.log(p), LOGP_FLOOR),
                               atol=1e-6)  # float32 similarities
    assert p[12:, 0].max() < p[:12, 0].min()  # the chairs are the ambiguous ones at 4 dims
    two = ViewSet(np.concatenate([omap.features, omap.features]), np.zeros((2 * len(omap), 0), np.float32),
                  np.tile(np.arange(len(omap)), 2))
    np.testing.assert_allclose(option_values(*args, views=two), p, rtol=1e-12)  # a mean over an object's views
    with pytest.raises(UsageError) as e:
        option_values(*args, value="prob")
    assert e.value.param == "value"
    assert parse_budget_proxy("views:logp") == ("views", "logp")
    for bad in ("views", "view:p", "fused:log", "fused:p:1"):
        with pytest.raises(UsageError) as e:
            parse_budget_proxy(bad)
        assert e.value.param == "budget_proxy"


def _caption_map(rng, d=32):
    """Six pairs whose members look exactly alike but whose captions differ, and a row of twelve chairs that the
    image tells apart but that share one caption."""
    pairs = np.repeat(rng.standard_normal((6, d)), 2, 0)
    chairs = rng.standard_normal(d) + 0.5 * rng.standard_normal((12, d))
    feats = np.concatenate([pairs, chairs]).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    caps = ["a ceramic coffee mug", "a potted cactus", "a laptop computer", "a framed painting", "a bowl of fruit",
            "a desk lamp", "a stack of books", "a wall clock", "a tennis racket", "a guitar", "a fire extinguisher",
            "a teddy bear"] + ["a wooden chair"] * 12
    objs = [MapObject(i + 1, caps[i], rng.uniform(-5, 5, 3), rng.uniform(0.2, 1.0, 3), 3) for i in range(len(caps))]
    return ObjectMap(objs, feats, "sim", "sim")


@pytest.mark.parametrize("method", ["pca-image+llmzip", "ssr2"])
def test_a_caption_is_stored_where_it_tells_objects_apart(rng, embedder, method):
    """The caption-dropping rule (the "uniform" proxy): objects whose images are identical keep the captions that
    tell them apart; a look-alike group that shares its caption drops it (its bytes buy nothing) and spends on
    dimensions. Fails for an allocator that always stores captions, and for the first budgets' proxy ("richest",
    still the default: validation rooms preferred it in R@1), which values an object's caption against every other
    object stored at its richest option — there a pair's partner looks told apart already."""
    omap = _caption_map(rng)
    choices, _ = budget_choices(from_bytes(_budgeted(omap, 24.0, method=method, budget_noise=ObservationNoise(0.15, 0.0),
                                                     budget_proxy="uniform", budget_rounds=3)[0]))
    assert sum(o.caption for o in choices[:12]) >= 10, [o.label for o in choices]
    assert not any(o.caption for o in choices[12:]) and min(o.dims for o in choices[12:]) >= 8, [o.label for o in choices]
    old, _ = budget_choices(from_bytes(_budgeted(omap, 24.0, method=method, budget_noise=ObservationNoise(0.15, 0.0),
                                                 budget_proxy="richest", budget_rounds=1)[0]))
    # the broken proxy breaks the rule: pairs left without the captions that tell them apart, or chairs paying for theirs
    assert sum(o.caption for o in old[:12]) < 10 or any(o.caption for o in old[12:]), [o.label for o in old]


def test_consistent_allocation_keeps_the_best_realised_value():
    """allocate_consistent returns, of the allocations it tried, the one with the highest realised value (each object
    at its choice, the others at theirs), and stops at a fixed point."""
    rng = np.random.default_rng(3)
    n, k = 8, 3
    costs = np.tile(np.array([1.0, 2.0, 3.0]), (n, 1))
    calls = []

    def value_of(others):  # an object's value falls when its neighbour sits at the same option
        calls.append(None if others is None else tuple(others))
        base = np.tile(np.array([0.2, 0.5, 0.7]), (n, 1)) + 0.01 * rng.standard_normal((n, k))
        if others is not None:
            for i in range(n):
                base[i, others[(i + 1) % n]] -= 0.4
        return base

    choice, _ = allocate_consistent(costs, value_of, 2.0 * n, rounds=4)
    assert calls[0] is None and 2 <= len(calls) <= 5
    assert costs[np.arange(n), choice].sum() <= 2.0 * n + 1e-9
    tried = calls[1:]  # every allocation tried was valued with the others at it
    realised = []
    for c in tried:
        v = np.tile(np.array([0.2, 0.5, 0.7]), (n, 1))
        for i in range(n):
            v[i, c[(i + 1) % n]] -= 0.4
        realised.append(v[np.arange(n), list(c)].sum())
    assert tuple(choice) in tried
    assert realised[tried.index(tuple(choice))] >= max(realised) - 0.1  # up to the values' jitter


def test_allocation_is_near_optimal_and_feasible():
    rng = np.random.default_rng(7)
    for trial in range(20):
        n, k = 6, 4
        costs = np.sort(rng.integers(1, 20, (n, k)), 1).astype(float)
        values = np.sort(rng.uniform(0, 1, (n, k)), 1)
        total = float(costs[:, 0].sum() + rng.integers(0, 40))
        choice = allocate(costs, values, total)
        spent = costs[np.arange(n), choice].sum()
        best = max(values[np.arange(n), c].sum() for c in itertools.product(range(k), repeat=n)
                   if costs[np.arange(n), c].sum() <= total)
        assert spent <= total + 1e-9
        assert values[np.arange(n), choice].sum() >= 0.93 * best, trial
    with pytest.raises(UsageError) as e:
        allocate(np.full((3, 2), 5.0), np.ones((3, 2)), 14.0)
    assert e.value.param == "budget" and "5.00 bytes per object" in str(e.value)


def test_bad_budgets_are_named(rng):
    omap = synthetic_map(rng, 12, 0, captions=True)
    for kw, param in [(dict(budget=0.0), "budget"), (dict(budget=-3.0), "budget"), (dict(budget=float("nan")), "budget"),
                      (dict(budget_total=0), "budget_total"), (dict(budget=10.0, budget_total=100.0), "budget"),
                      (dict(budget=1.0), "budget")]:  # 1 B/object: not even the size tags fit
        with pytest.raises(UsageError) as e:
            compress_map(object_map=omap, method="pca-image+llmzip", dims=DIMS, text_codec="raw", **kw)
        assert e.value.param == param, kw
    with pytest.raises(UsageError) as e:
        compress_map(object_map=omap, method="ae-image", dims=[4], budget=10.0)
    assert e.value.param == "budget"


def test_corrupt_budget_tag_is_named(rng, embedder):
    omap = synthetic_map(rng, 16, 0, captions=True)
    cont = from_bytes(_budgeted(omap, 9.0, budget_noise=ObservationNoise(0.0, 0.0))[0])
    recs = list(cont.records)
    recs[5].vector = bytes([0xFE]) + recs[5].vector[1:]  # a size index past the container's sizes
    bad = from_bytes(to_bytes(cont.header, cont.params, recs))
    with pytest.raises(ContainerError, match="record 5"):
        _decode(bad, text_embedder=embedder)
    recs = list(cont.records)
    i = next(k for k, r in enumerate(recs) if r.caption)
    recs[i].vector = bytes([recs[i].vector[0] & 0xFE]) + recs[i].vector[1:]  # says dropped, holds a caption
    with pytest.raises(ContainerError, match=f"record {i}"):
        _decode(from_bytes(to_bytes(cont.header, cont.params, recs)), text_embedder=embedder)
    header = dict(cont.header, budget=dict(cont.header["budget"], sizes=[0, 4, 99]))
    with pytest.raises(ContainerError, match="budget sizes"):
        from_bytes(to_bytes(header, cont.params, cont.records))


def test_blocks_and_rows_of_a_uniform_choice_match_the_codec(rng, embedder):
    """One option for every object: the block form is the codec's own match, shifted and scaled."""
    omap = synthetic_map(rng, 20, 2, captions=True)
    cont = _uniform(omap, 8)
    u = _decode(cont, text_embedder=embedder)
    codec = cont.codec()
    emb = embedder.embed(omap.captions)
    o = Option(8, True)
    layout = blocks([o], emb.shape[1])
    rows = map_rows(codec, [o] * 20, list(u.vectors), emb, layout, {o: (0.25, 0.5)})
    q = query_rows(codec, omap.features, emb, layout)
    np.testing.assert_allclose(q @ rows.T, (u.query(omap.features, emb) @ u.match.T - 0.25) / 0.5, atol=2e-5)
