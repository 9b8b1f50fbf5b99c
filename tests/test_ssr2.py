"""ssr2 (compression/ssr2.py): trained on the map's own single views, from the PCA start, with the caption's
share learned per size; and the map's views (mapping.MapViews) on disk."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import synthetic_map

from ssrloc.compression import fit, from_bytes, retrieval_metrics
from ssrloc.compression.ssr2 import SSR2Config, ViewSet, train_ssr2
from ssrloc.core.errors import MapError
from ssrloc.core.geometry import unit_rows
from ssrloc.experiments.compress import compress_map
from ssrloc.mapping import MapViews, ObjectMap

DIMS = (4, 8)


def _task(rng, *, caption_signal: float, image_signal: float = 1.0, n: int = 40, per: int = 6, d: int = 64, t: int = 16):
    """A map whose largest feature variance is per-object nuisance the views do not share (dims 0..15: what PCA
    keeps first), the identity in the low-variance rest; captions carry `caption_signal` of the identity.
    -> (map features, map text, training views, query views (fresh draws of the same objects))."""
    s = image_signal * rng.normal(0, 1, (n, d)) * (np.arange(d) >= 16)
    tid = rng.normal(0, 1, (n, t))

    def views(k):
        owner = np.repeat(np.arange(n), k)
        nuis = 3.0 * rng.normal(0, 1, (len(owner), d)) * (np.arange(d) < 16)
        f = s[owner] + 0.7 * rng.normal(0, 1, (len(owner), d)) + nuis
        tv = caption_signal * tid[owner] + rng.normal(0, 1, (len(owner), t))
        return ViewSet(unit_rows(f).astype(np.float32), tv.astype(np.float32), owner)

    feats = unit_rows(s + 3.0 * rng.normal(0, 1, (n, d)) * (np.arange(d) < 16)).astype(np.float32)
    text = (caption_signal * tid + 0.3 * rng.normal(0, 1, (n, t))).astype(np.float32)
    return feats, text, views(per), views(3)


def _with_views(omap, rng, per: int = 4):
    """The map with `per` single views of each object: its feature plus noise (0.2), its caption."""
    owner = np.repeat(np.arange(len(omap)), per)
    vf = unit_rows(omap.features[owner] + 0.2 * rng.normal(0, 1, (len(owner), omap.features.shape[1]))).astype(np.float32)
    omap.views = MapViews(vf, owner.astype(np.int32), [omap.captions[i] for i in owner])
    return omap


def _r1(codec, feats, text, q: ViewSet, c: int) -> float:
    m = codec.match_vectors(codec.decode_vectors(codec.encode_vectors(feats, text, c), c), text)
    return retrieval_metrics(codec.query(q.features, q.text, c), q.owner, m, np.arange(len(feats)))["recall_at_1"]


def test_trained_on_views_beats_its_pca_start_on_fresh_views(rng):
    feats, text, train, query = _task(rng, caption_signal=0.5)
    s2 = fit("ssr2", feats, text, DIMS, bits=8, views=train)
    pca = fit("pca-image+llmzip", feats, text, DIMS, bits=8)
    for c in DIMS:
        a, b = _r1(s2, feats, text, query, c), _r1(pca, feats, text, query, c)
        assert a >= b + 0.25, (c, a, b)  # PCA keeps the nuisance; the views teach the identity directions
    epoch, r_start, r_kept, n = s2.params["s2.fit"]
    assert n == len(train) and epoch > 0 and r_kept >= r_start


def test_without_views_ssr2_is_exactly_pca_plus_caption(rng):
    feats, text, _, query = _task(rng, caption_signal=1.0)
    s2 = fit("ssr2", feats, text, DIMS, bits=8)
    pca = fit("pca-image+llmzip", feats, text, DIMS, bits=8)
    assert s2.params["s2.fit"][0] == 0 and np.all(s2.params["s2.share"] == 0.5)
    assert all(np.all(np.isfinite(v)) for v in s2.params.values())  # a container holds only finite parameters
    for c in DIMS:
        np.testing.assert_allclose(s2.query(query.features, query.text, c), pca.query(query.features, query.text, c),
                                   atol=1e-5)


@pytest.mark.parametrize("caption_signal, image_signal, low, high", [(0.0, 1.0, 0.0, 0.3), (3.0, 0.15, 0.6, 1.0)])
def test_caption_share_is_learned_per_task(rng, caption_signal, image_signal, low, high):
    """Uninformative captions lose their share; informative captions beside a weak image gain it (fixed 0.5, the
    baselines' rule and the validated default, fails both)."""
    feats, text, train, _ = _task(rng, caption_signal=caption_signal, image_signal=image_signal)
    params, fitted = train_ssr2(feats, text, train, DIMS, SSR2Config(share_lr=0.05), seed=0)
    assert fitted["trained_on"] == "views"
    assert np.all((params["s2.share"] >= low) & (params["s2.share"] <= high)), params["s2.share"]


def test_same_seed_same_bytes_and_the_share_travels_in_the_container(rng, embedder):
    omap = _with_views(synthetic_map(rng, 30, 0, captions=True), np.random.default_rng(5))
    cfg = SSR2Config(share_lr=0.05)
    a, s = compress_map(object_map=omap, method="ssr2", dims=list(DIMS), text_codec="raw", ssr2_cfg=cfg)
    b, _ = compress_map(object_map=omap, method="ssr2", dims=list(DIMS), text_codec="raw", ssr2_cfg=cfg)
    assert a == b and s.fit["views"] == len(omap.views.owner)
    codec = from_bytes(a).codec()
    assert codec.text_weight_for(4) == pytest.approx(float(codec.params["s2.share"][0]))
    assert codec.text_weight_for(8) == pytest.approx(float(codec.params["s2.share"][1]))


def test_map_views_round_trip_and_corruption_is_named(rng, tmp_path):
    omap = synthetic_map(rng, 12, 0, captions=True)
    owner = np.repeat(np.arange(len(omap)), 3).astype(np.int32)
    omap.views = MapViews(omap.features[owner], owner, [f"view {i}" for i in range(len(owner))])
    omap.save(tmp_path / "m")
    back = ObjectMap.load(tmp_path / "m")
    np.testing.assert_allclose(back.views.features, omap.views.features, atol=1e-3)  # stored as float16
    assert back.views.captions == omap.views.captions and np.array_equal(back.views.owner, owner)
    path = tmp_path / "m" / "views.safetensors"
    raw = bytearray(path.read_bytes())
    raw[-3] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(MapError, match="views.safetensors.*checksum"):
        ObjectMap.load(tmp_path / "m")
    path.unlink()
    with pytest.raises(MapError, match="views.safetensors.*missing"):
        ObjectMap.load(tmp_path / "m")
    with pytest.raises(MapError, match="owners"):
        ObjectMap(omap.objects, omap.features, "sim", "sim", views=MapViews(omap.features[:2], np.array([0, 99], np.int32),
                                                                              ["a", "b"]))
    meta = json.loads((tmp_path / "m" / "objects.json").read_text())
    assert "views_sha256" in meta


def test_corpus_views_offset_owners_and_compare_within_their_own_map(rng, embedder):
    from ssrloc.experiments.codecs import corpus_views

    maps = [synthetic_map(rng, n, s, captions=True) for s, n in ((0, 10), (1, 14))]
    for m in maps:
        owner = np.repeat(np.arange(len(m)), 2).astype(np.int32)
        m.views = MapViews(m.features[owner], owner, [m.captions[i] for i in owner])
    v = corpus_views(maps, embedder)
    assert len(v) == 48 and v.owner[20:].min() == 10 and v.owner.max() == 23
    assert np.array_equal(v.group, np.repeat([0, 1], [20, 28])) and np.array_equal(v.object_group[v.owner], v.group)
    with pytest.raises(ValueError, match="group"):
        ViewSet(v.features, v.text, v.owner, np.zeros(48, int), v.object_group)
    feats = np.concatenate([m.features for m in maps])
    text = embedder.embed([c for m in maps for c in m.captions])
    a, _ = train_ssr2(feats, text, v, DIMS, SSR2Config(epochs=30, batch=16), seed=3)  # batches of views
    b, _ = train_ssr2(feats, text, v, DIMS, SSR2Config(epochs=30, batch=16), seed=3)
    assert all(np.array_equal(a[k], b[k]) for k in a)  # same seed, same weights


def test_a_corpus_view_is_scored_against_its_own_maps_objects_only(rng):
    """A fleet corpus: three maps of 5, 7 and 4 objects. The grouped loss (each view against its own map's padded
    row) equals a plain per-view reference: the softmax over that map's objects only, its own object rebuilt from
    the other views (leave-one-out), image and caption cosines at share 0.5."""
    import torch

    from ssrloc.compression.ssr2 import _Model, pca_start

    sizes, d, t, per = (5, 7, 4), 12, 6, 3
    n = sum(sizes)
    object_group = np.repeat(np.arange(3), sizes)
    feats = unit_rows(rng.normal(0, 1, (n, d))).astype(np.float32)
    text = rng.normal(0, 1, (n, t)).astype(np.float32)
    owner = np.repeat(np.arange(n), per)
    vf = unit_rows(feats[owner] + 0.3 * rng.normal(0, 1, (len(owner), d))).astype(np.float32)
    vt = (text[owner] + 0.3 * rng.normal(0, 1, (len(owner), t))).astype(np.float32)
    views = ViewSet(vf, vt, owner, object_group[owner], object_group)
    cfg = SSR2Config(tau=0.1)
    W, b = pca_start(feats, 4)
    model = _Model(feats, text, views, (4,), cfg, W, b)
    batch = model._tensors(np.arange(len(owner)))
    with torch.no_grad():
        got = torch.nn.functional.cross_entropy(model.logits(*batch, 0, 4), batch[2]).item()

    def n_(x):
        return x / np.linalg.norm(x, axis=-1, keepdims=True)

    proj = lambda x: n_(x @ W.T + b)  # noqa: E731
    losses = []
    for v in range(len(owner)):
        mine = np.flatnonzero(object_group == object_group[owner[v]])
        rest = vf[owner == owner[v]].sum(0) - vf[v]
        img = proj(feats[mine]) @ proj(vf[v])
        img[mine == owner[v]] = proj(n_(rest)) @ proj(vf[v])
        s = (0.5 * img + 0.5 * n_(text[mine]) @ n_(vt[v])) / cfg.tau
        losses.append(np.log(np.exp(s - s.max()).sum()) + s.max() - s[mine == owner[v]][0])
    assert got == pytest.approx(float(np.mean(losses)), rel=1e-5)


def test_a_filter_that_takes_codec_spreads_runs_ssr2_maps_at_their_own(rng, embedder):
    """ssr2 states its association spread (1.0, chosen on validation rooms at τ 0.1); a filter with
    `codec_tau_spread` takes it, the default profiles' filters (every kind since rooms train ssr2 at τ 0.5:
    profile.py) keep the rule's 0.6; a PCA map keeps 0.6 in both. The temperature the filter then uses is spread x
    the map's similarity std: 1.0 / 0.6 of the rule's for ssr2 under the codec's spread."""
    from dataclasses import replace

    from ssrloc.core.types import SceneKind
    from ssrloc.experiments.localize import decode_map, filter_map
    from ssrloc.experiments.profile import DEFAULT_PROFILES
    from ssrloc.mcl import ParticleFilter
    from ssrloc.mcl.localize import map_config

    omap = _with_views(synthetic_map(rng, 30, 0, captions=True), rng)
    assert not any(p.filter.codec_tau_spread for p in DEFAULT_PROFILES.values())
    street = DEFAULT_PROFILES[SceneKind.KITTI].filter
    room = replace(DEFAULT_PROFILES[SceneKind.REPLICA].filter, codec_tau_spread=True)
    assert room.tau_spread == street.tau_spread == 0.6
    taus = {}
    for method in ("ssr2", "pca-image+llmzip"):
        data, _ = compress_map(object_map=omap, method=method, dims=list(DIMS), text_codec="raw")
        fmap = filter_map(decode_map(from_bytes(data), 8))
        assert fmap.tau_spread == (1.0 if method == "ssr2" else None)
        for name, cfg in (("room", room), ("street", street)):
            used = map_config(cfg, fmap)
            assert used.tau_spread == (1.0 if (method, name) == ("ssr2", "room") else 0.6)
            taus[method, name] = ParticleFilter(used, np.random.default_rng(0), fmap.centroids, fmap.extents,
                                                fmap.match).tau
    assert taus["ssr2", "room"] == pytest.approx(taus["ssr2", "street"] / 0.6, rel=1e-6)
    assert taus["pca-image+llmzip", "room"] == taus["pca-image+llmzip", "street"]


def test_a_rooms_ssr2_fit_takes_the_room_profiles_temperature(rng, embedder):
    """compress_map fits ssr2 at the map's kind's settings (KindProfile.ssr2): a room map at the room's τ 0.5 (the
    bytes of an explicit SSR2Config(tau=0.5), not of the default τ 0.1), the same map recorded as a street at SSR2Config's
    default; a map of no known kind at the default too. Fails if compress_map ignores the profile."""
    from dataclasses import replace

    from ssrloc.experiments.profile import DEFAULT_PROFILES, map_profile
    from ssrloc.core.types import SceneKind

    assert DEFAULT_PROFILES[SceneKind.REPLICA].ssr2.tau == 0.5 and DEFAULT_PROFILES[SceneKind.KITTI].ssr2 == SSR2Config()
    assert map_profile({"kind": "no-such-kind"}).ssr2 == map_profile(None).ssr2 == SSR2Config()
    room = _with_views(synthetic_map(rng, 30, 0, captions=True), rng)  # scene {"kind": "replica", ...}
    street = replace(room, scene={**room.scene, "kind": "kitti"})

    def data(omap, cfg=None):
        return compress_map(object_map=omap, method="ssr2", dims=list(DIMS), text_codec="raw", ssr2_cfg=cfg)[0]

    at_default, at_room_tau = data(room, SSR2Config()), data(room, SSR2Config(tau=0.5))
    assert at_default != at_room_tau  # the temperature changes the fit here (else the test could not fail)
    assert data(room) == at_room_tau
    assert data(street) == data(street, SSR2Config())


def _two_kinds(rng, n: int = 30, per: int = 4, d: int = 64):
    """Two scene kinds (one map each) whose objects differ in different directions of the unit sphere: kind 0
    about a mean along dims 8..11, spread over dims 0..7 (std ~0.17 a dim once unit), kind 1 about a mean along
    dims 12..15, wider in each of dims 16..31 (~0.23), where kind 0's single views scatter too (a nuisance its
    objects do not hold); captions say nothing (one text, a little noise).
    -> (features, text, kinds, training views (grouped by map), fresh query views)."""
    mu = np.zeros((2, d))
    mu[0, 8:12], mu[1, 12:16] = 2.5, 2.5
    spread = np.zeros((2, d))
    spread[0, :8], spread[1, 16:32] = 1.0, 3.0
    kinds = np.repeat([0, 1], n)
    raw = mu[kinds] + spread[kinds] * rng.normal(0, 1, (2 * n, d))
    text = (np.ones((2 * n, 8)) + 0.01 * rng.normal(0, 1, (2 * n, 8))).astype(np.float32)

    def views(k):
        owner = np.repeat(np.arange(2 * n), k)
        nuisance = np.where(kinds[owner, None] == 0, spread[1] / 3, 0.0)
        f = raw[owner] + (0.3 * spread[kinds[owner]] + nuisance) * rng.normal(0, 1, (len(owner), d))
        return ViewSet(unit_rows(f).astype(np.float32), text[owner], owner, kinds[owner], kinds)

    return unit_rows(raw).astype(np.float32), text, kinds, views(per), views(2)


def test_kind_conditioned_start_keeps_each_kinds_directions(rng):
    """The pooled PCA start spends its first directions on the gap between the kinds' means and on the wider
    kind; `kind_start` (each kind about its own mean, scaled to unit variance) keeps the narrow kind's directions
    and offsets each kind by its own mean."""
    from ssrloc.compression.pca import pca
    from ssrloc.compression.ssr2 import kind_start

    feats, _, kinds, _, _ = _two_kinds(rng)
    a = feats[kinds == 0] - feats[kinds == 0].mean(0)

    def share(W):
        return float(((a @ W.T) ** 2).sum() / (a**2).sum())

    W, b = kind_start(feats, kinds, 8)
    pooled = pca(feats, 8)[1]
    assert share(W[:4]) > 0.4 and share(W) > 0.6, (share(W[:4]), share(W))  # measured 0.59, 0.72
    assert share(pooled[:4]) < 0.05 and share(W) > share(pooled) + 0.3, (share(pooled[:4]), share(pooled))
    for k in (0, 1):  # b_k = -W mu_k: each kind's objects projected about their own mean
        assert np.abs((feats[kinds == k] @ W.T + b[k]).mean(0)).max() < 1e-5
    with pytest.raises(ValueError, match="kinds"):
        kind_start(feats, np.full(len(feats), 1), 8)  # kind 0 absent


def test_per_kind_codecs_share_one_projection_and_retrieve_the_narrow_kind(rng):
    """fit_kinds: one codec per kind, the same trained G, each with its kind's offset and ranges; on the narrow kind
    its codec retrieves fresh views far better than one pooled ssr2 fit on the same corpus (whose first
    directions are the other kind's); one kind, or a method without offsets, is refused by name."""
    from ssrloc.compression import fit_kinds
    from ssrloc.core.errors import UsageError

    feats, text, kinds, train, query = _two_kinds(rng)
    cfg = SSR2Config(epochs=20)
    per_kind = fit_kinds("ssr2", feats, text, (4, 8), kinds, bits=8, views=train, ssr2_cfg=cfg)
    pooled = fit("ssr2", feats, text, (4, 8), bits=8, views=train, ssr2_cfg=cfg)
    assert len(per_kind) == 2
    assert np.array_equal(per_kind[0].params["s2.weight"], per_kind[1].params["s2.weight"])
    assert not np.allclose(per_kind[0].params["s2.bias"], per_kind[1].params["s2.bias"], atol=1e-3)
    own = kinds == 0
    q = np.flatnonzero(own[query.owner])
    qv = ViewSet(query.features[q], query.text[q], query.owner[q])
    for c in (4, 8):
        a = _r1(per_kind[0], feats[own], text[own], qv, c)
        b = _r1(pooled, feats[own], text[own], qv, c)
        assert a >= b + 0.3, (c, a, b)
    with pytest.raises(UsageError, match="two kinds"):
        fit_kinds("ssr2", feats, text, (4,), np.zeros(len(feats), int), bits=8, views=train)
    with pytest.raises(UsageError, match="offsets"):
        fit_kinds("pca-image+llmzip", feats, text, (4,), kinds, bits=8)


def test_kind_balance_weighs_each_kinds_views_alike(rng):
    """`kind_balance`: in a cross-kind fit whose kinds have 2 and 6 views an object, the loss and the held-out R@1
    are the mean of the two kinds' means, not of all views (which the 6-view kind would own three quarters of);
    without it, the plain mean."""
    import torch

    from ssrloc.compression.ssr2 import _Model, kind_start

    feats, text, kinds, _, _ = _two_kinds(rng, n=10)
    per = np.where(kinds == 0, 2, 6)
    owner = np.repeat(np.arange(len(feats)), per)
    vf = unit_rows(feats[owner] + 0.1 * rng.normal(0, 1, (len(owner), feats.shape[1]))).astype(np.float32)
    views = ViewSet(vf, text[owner], owner, kinds[owner], kinds)
    W, b = kind_start(feats, kinds, 4)
    for balance in (True, False):
        model = _Model(feats, text, views, (4,), SSR2Config(kind_balance=balance), W, b, kinds)
        batch = model._tensors(np.arange(len(owner)))
        with torch.no_grad():
            ce = torch.nn.functional.cross_entropy(model.logits(*batch, 0, 4), batch[2], reduction="none").numpy()
            got = model._mean(torch.from_numpy(ce), batch[6]).item()
        vk = kinds[owner]  # _tensors orders views by map; these are in map order already
        want = 0.5 * (ce[vk == 0].mean() + ce[vk == 1].mean()) if balance else ce.mean()
        assert got == pytest.approx(float(want), rel=1e-5), balance
    assert abs(0.5 * (ce[vk == 0].mean() + ce[vk == 1].mean()) - ce.mean()) > 1e-3  # the two weightings differ here
