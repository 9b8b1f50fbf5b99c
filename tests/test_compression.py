"""SSR, baselines, quantization and the .ssrz container."""

import numpy as np
import pytest

from ssrloc import ContainerError, UsageError
from ssrloc.compression import build_container, decode_container, fit, from_bytes, retrieval_metrics
from ssrloc.compression.container import Record, to_bytes
from ssrloc.compression.quantize import pack, unpack


@pytest.mark.parametrize("bits", [4, 6, 8, 16, 32])
def test_quantization_round_trip(bits, rng):
    v = rng.uniform(-1, 1, 13).astype(np.float32)
    lo, hi = np.full(13, -1.0), np.full(13, 1.0)
    b = pack(v, lo, hi, bits)
    assert len(b) == (13 * bits + 7) // 8
    tol = {4: 2 / 15, 6: 2 / 63, 8: 2 / 255, 16: 1e-3, 32: 0}[bits]
    np.testing.assert_allclose(unpack(b, 13, lo, hi, bits), v, atol=tol / 2 + 1e-7)
    # nested prefix: the first ceil(c * bits / 8) bytes decode the first c values
    np.testing.assert_allclose(unpack(b[: (5 * bits + 7) // 8], 5, lo, hi, bits), unpack(b, 13, lo, hi, bits)[:5])


def _synthetic_map(rng, n=60, d=128, groups=6):
    """Objects in `groups` look-alike groups (shared 'caption'), separated by an instance part."""
    base = rng.standard_normal((groups, d))
    inst = rng.standard_normal((n, d))
    g = np.arange(n) % groups
    feats = base[g] + 0.8 * inst
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    text = rng.standard_normal((groups, 24))[g]
    return feats.astype(np.float32), text.astype(np.float32), g


def _queries(feats, rng, noise=0.35):
    q = feats + noise * rng.standard_normal(feats.shape) / np.sqrt(feats.shape[1])
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def test_ssr_matryoshka_recall_does_not_fall_with_c(rng):
    feats, text, _ = _synthetic_map(rng)
    dims = (2, 4, 8, 16, 32)
    codec = fit("ssr", feats, text, dims, bits=32)
    q = _queries(feats, rng)
    ids = np.arange(len(feats))
    r1 = []
    for c in dims:
        m = codec.match_vectors(codec.decode_vectors(codec.encode_vectors(feats, text, c), c), text)
        r1.append(retrieval_metrics(codec.query(q, text, c), ids, m, ids)["recall_at_1"])
    assert all(b >= a - 0.02 for a, b in zip(r1, r1[1:])), r1
    assert r1[-1] > 0.9


def test_ssr_beats_pca_image_with_text_at_small_dims(rng):
    feats, text, _ = _synthetic_map(rng)
    q = _queries(feats, rng)
    ids = np.arange(len(feats))
    ssr = fit("ssr", feats, text, (4, 8), bits=32)
    pca = fit("pca-image+llmzip", feats, text, (4, 8), bits=32)
    for c in (4, 8):
        res = {}
        for name, codec in (("ssr", ssr), ("pca", pca)):
            m = codec.match_vectors(codec.decode_vectors(codec.encode_vectors(feats, text, c), c), text)
            res[name] = retrieval_metrics(codec.query(q, text, c), ids, m, ids)["recall_at_1"]
        assert res["ssr"] >= res["pca"], (c, res)


def test_unknown_method_and_bad_bits():
    with pytest.raises(UsageError, match="--method"):
        fit("magic", np.eye(3, dtype=np.float32), None, [2])
    with pytest.raises(UsageError, match="--bits"):
        fit("pca-image", np.eye(3, dtype=np.float32), None, [2], bits=5)


def _objmap(rng, n=12, d=32):
    from ssrloc.mapping import MapObject, ObjectMap

    feats = rng.standard_normal((n, d)).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    objs = [MapObject(i + 1, f"obj {i}", rng.uniform(-5, 5, 3), rng.uniform(0.1, 2, 3), 3, i + 1) for i in range(n)]
    return ObjectMap(objs, feats, "sim", "sim")


@pytest.mark.parametrize("method,dims", [("full", [1]), ("pca-image", [4, 8]), ("ae-image", [6])])
def test_container_round_trip_exact_and_byte_accounting(method, dims, rng):
    omap = _objmap(rng)
    codec = fit(method, omap.features, None, dims, bits=8)
    c = max(codec.dims)
    data = build_container(omap, codec, c)
    cont = from_bytes(data)
    assert [r.id for r in cont.records] == [o.id for o in omap.objects]
    again = to_bytes(cont.header, cont.params, cont.records)
    assert again == data  # write -> read -> write is byte-exact
    dec = decode_container(cont)
    np.testing.assert_array_equal(dec.vectors, codec.decode_vectors(codec.encode_vectors(omap.features, None, c), c))
    np.testing.assert_allclose(dec.centroids, omap.centroids, atol=5e-4)
    # reported bytes/object == payload bytes actually in the file
    payload = sum(len(r.vector) + len(r.caption) for r in cont.records)
    assert dec.bytes_per_object == payload / len(omap)
    assert len(cont.records[0].vector) == codec.vector_bytes(c)
    assert data.count(cont.records[3].vector) >= 1


def test_container_detects_every_corruption_and_truncation(rng):
    omap = _objmap(rng, n=8)
    data = build_container(omap, fit("pca-image", omap.features, None, [8], bits=8), 8)
    silent = 0
    for _ in range(1000):
        b = bytearray(data)
        i = int(rng.integers(len(b)))
        b[i] = (b[i] + int(rng.integers(1, 256))) % 256
        try:
            from_bytes(bytes(b))
            silent += 1
        except ContainerError:
            pass
    assert silent == 0
    for n in range(len(data)):
        with pytest.raises(ContainerError):
            from_bytes(data[:n])


def test_container_refuses_other_ssr_model_and_other_lm(rng, llmzip, embedder):
    from ssrloc.compression import load_text_codec

    omap = _objmap(rng, n=6)
    emb = embedder.embed(omap.captions)
    a = fit("ssr", omap.features, emb, [4, 8], bits=8, seed=0)
    b = fit("ssr", omap.features, emb, [4, 8], bits=8, seed=1)
    data = build_container(omap, a, 8, llmzip, embedder, emb)
    cont = from_bytes(data)
    assert decode_container(cont, llmzip, embedder).captions == omap.captions
    # SSR weights from another model under this header -> refused
    cont.params = b.params
    with pytest.raises(ContainerError, match="weights hash mismatch"):
        decode_container(cont, llmzip, embedder)
    other = load_text_codec("llmzip", context="Another instruction.\n")
    with pytest.raises(ContainerError, match="another LM, context or settings"):
        decode_container(from_bytes(data), other, embedder)


@pytest.mark.parametrize("method,quality", [("jpeg", 50), ("jp2", 30)])
def test_image_codec_baseline_reextracts_features(method, quality, small_replica, tmp_path):
    """Crops stored as JPEG / JPEG 2000; decoding re-extracts EfficientNet features from the decoded pixels."""
    from ssrloc import pipeline

    _, data = small_replica
    omap, _ = pipeline.map_dataset(data, tmp_path / "m", features="efficientnet-lite0")
    blob, info = pipeline.compress_map(tmp_path / "m", method, [quality], 8, None)
    cont = from_bytes(blob)
    assert info["bytes_per_object"][quality] == np.mean([len(r.vector) for r in cont.records])
    dec, _ = pipeline.decode_for(blob, None)
    cos = np.sum(dec.match * omap.features, axis=1)  # re-extracted vs fused multi-view features
    assert np.median(cos) > 0.6
    with pytest.raises(UsageError, match="pixel feature backend"):
        pipeline.compress_map(None, method, [quality], 8, None, object_map=_objmap(np.random.default_rng(0)))
