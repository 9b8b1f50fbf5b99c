"""Shared codecs (`.ssrc`): fitted once on several maps, referenced by containers by identity; containers
then carry no weights, decode only with their codec, and evaluation refuses the codec's training scenes."""

from __future__ import annotations

import numpy as np
import pytest

from ssrloc import ContainerError, UsageError
from ssrloc.compression import byte_stats, codec_from_bytes, decode_container, from_bytes, read_codec
from ssrloc.compression.container import RECORD_OVERHEAD, Record, text_codec_matches, to_bytes
from ssrloc.experiments.codecs import train_codec
from ssrloc.experiments.compress import append_map, compress_map
from ssrloc.experiments.evaluate import evaluate
from ssrloc.mapping import MapObject, ObjectMap

from helpers import synthetic_map as _map


def accepted_corruptions(data: bytes, read, rng, n: int = 1000) -> int:
    """How many of n random corruptions of `data` (one flipped bit, or a truncation, half each) `read`
    accepts instead of raising ContainerError."""
    accepted = 0
    for _ in range(n):
        b = bytearray(data)
        if rng.random() < 0.5:
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
        else:
            b = b[:int(rng.integers(len(b)))]
        try:
            read(bytes(b))
            accepted += 1
        except ContainerError:
            pass
    return accepted


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    d = tmp_path_factory.mktemp("codecs")
    rng = np.random.default_rng(0)
    paths = []
    for seed in (100, 101, 102):
        p = d / f"map{seed}"
        _map(rng, 150, seed).save(p)
        paths.append(p)
    s = train_codec(maps=paths, method="pca-image", dims=[4, 8, 16], bits=8, out=d / "c.ssrc")
    test_map = _map(rng, 120, 0)
    return d, s, read_codec(d / "c.ssrc"), test_map


def test_shared_codec_container_carries_no_weights_and_decodes_with_its_codec(shared):
    d, summary, codec, omap = shared
    assert summary.objects == 450 and summary.scene_seeds == {"replica": [100, 101, 102]}
    data, s = compress_map(object_map=omap, codec=codec, out=d / "x.ssrz")
    cont = from_bytes(data)
    assert cont.shared and cont.params == {}
    stats = byte_stats(cont)
    assert stats.file_bytes == len(data) and stats.payload_bytes <= 16  # entropy-coded 16 dims at 8 bits
    # a version-3 container states only the codec identity, stored dims, text codec and caption backend:
    # magic 4 + version 2 + identity 16 + dims 2 + text codec 1 + backend 1 + "sim" 3 + count 4 + file CRC 4
    assert stats.fixed_bytes == 37 and stats.file_bytes == len(data)
    per_map, _ = compress_map(object_map=omap, method="pca-image", dims=[4, 8, 16])
    assert len(per_map) > len(data) + 16 * 64 * 4  # the per-map container carries its 16 x 64 float32 basis
    with pytest.raises(ContainerError, match="shared"):
        decode_container(cont, 8)
    dec = decode_container(cont.with_codec(codec), 8)
    ref = codec.codec.decode_vectors(codec.codec.encode_vectors(omap.features, None, 8), 8)
    np.testing.assert_allclose(dec.vectors, ref, atol=1e-6)


def test_other_codec_and_corrupt_codec_files_are_refused(shared):
    d, _, codec, omap = shared
    data, _ = compress_map(object_map=omap, codec=codec)
    other = train_codec(maps=[d / "map100"], method="pca-image", dims=[4, 8, 16], bits=8, out=d / "other.ssrc")
    with pytest.raises(ContainerError, match="needs shared codec"):
        from_bytes(data).with_codec(read_codec(other.out))
    assert accepted_corruptions((d / "c.ssrc").read_bytes(), codec_from_bytes, np.random.default_rng(3)) == 0


def test_codec_for_other_features_and_eval_on_training_seeds_are_refused(shared, tmp_path):
    d, _, codec, omap = shared
    wrong = ObjectMap(omap.objects, np.ones((len(omap), 32), np.float32) / np.sqrt(32), "sim", "sim")
    with pytest.raises(UsageError, match="trained on sim features"):
        compress_map(object_map=wrong, codec=codec)
    with pytest.raises(UsageError, match="training data"):
        evaluate(out=tmp_path / "r", kind="replica", scenes=2, scene_seed=101, codec=d / "c.ssrc")


def test_shared_container_layout_round_trips_every_text_codec_and_refuses_1000_corruptions(shared):
    """The version-3 prelude (a prefix of the codec identity, stored dims, the text codec as a tag and, for
    LLMZip, the first 64 bits of its identity): written and read back for each text codec; any flipped bit
    or truncation of a shared container is refused, and the refused file never decodes."""
    d, _, codec, omap = shared
    base = {"codec": "shared", "codec_identity": codec.identity, "stored_dims": 8, "caption_backend": "hf:some/vlm",
            "objects": 2}
    recs = [Record(1, np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.2, 0.1]), b"\x01" * 8, b"ab"),
            Record(7, np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0]), b"\x02" * 8, b"cd")]
    llmzip_id = "0123456789abcdef" * 2
    for tc, fixed in ((None, 45), ("zlib", 45), ("raw-utf8", 45), (llmzip_id, 53)):
        data = to_bytes(dict(base, text_codec=tc), {}, recs)
        assert len(data) == fixed + sum(RECORD_OVERHEAD + 10 for _ in recs)
        c = from_bytes(data, "x.ssrz")
        assert c.shared and c.header["stored_dims"] == 8 and c.header["caption_backend"] == "hf:some/vlm"
        assert [r.id for r in c.records] == [1, 7] and c.records[1].vector == b"\x02" * 8
        stored = c.header["text_codec"]
        assert stored == (llmzip_id[:16] if tc == llmzip_id else tc)
        if tc is not None:
            assert text_codec_matches(stored, tc) and not text_codec_matches(stored, "f" * 32)
        assert to_bytes(c.header, {}, c.records) == data  # what was read writes back identically
    with pytest.raises(ContainerError, match="method"):  # without its codec it cannot say what it holds
        from_bytes(data).method
    data, _ = compress_map(object_map=omap, codec=codec)
    assert accepted_corruptions(data, lambda b: decode_container(from_bytes(b).with_codec(codec), 8),
                                np.random.default_rng(5)) == 0


def _raw(records) -> list[bytes]:
    from ssrloc.compression.records import record_bytes

    return [record_bytes(r) for r in records]


def _moved(omap, dx: float, jitter: float = 0.0, seed: int = 0):
    """The same objects `dx` metres further along x (another place), centroids jittered by up to `jitter`."""
    rng = np.random.default_rng(seed)
    objs = [MapObject(o.id, o.caption, o.centroid + [dx, 0, 0] + rng.uniform(-jitter, jitter, 3), o.extent, o.n_detections)
            for o in omap.objects]
    return ObjectMap(objs, omap.features.copy(), omap.feature_backend, omap.caption_backend)


def test_append_grows_a_shared_container_like_compressing_the_union(shared, tmp_path):
    """Appending two maps of other places adds their objects as records with fresh ids and leaves every earlier
    record's bytes as they were; the result decodes to what compressing the union gives. An object re-observed
    (within the match radius) replaces its record in place, keeping its id; nothing is refitted."""
    d, _, codec, omap = shared
    a, b, c = omap, _moved(omap, 100.0), _moved(omap, 200.0)
    for i, m in enumerate((b, c)):
        m.save(tmp_path / f"m{i}")
    box = tmp_path / "grow.ssrz"
    compress_map(object_map=a, codec=codec, out=box)
    first = from_bytes(box.read_bytes()).records
    s1 = append_map(to=box, map_dir=tmp_path / "m0", codec=codec)
    s2 = append_map(to=box, map_dir=tmp_path / "m1", codec=codec)
    assert (s1.appended, s1.updated, s2.appended, s2.updated) == (len(b), 0, len(c), 0)
    grown = from_bytes(box.read_bytes())
    assert _raw(grown.records[:len(first)]) == _raw(first)  # untouched records: byte for byte
    n = len(a)
    union = ObjectMap([MapObject(k + 1, o.caption, o.centroid, o.extent, o.n_detections)
                       for k, o in enumerate(a.objects + b.objects + c.objects)],
                      np.concatenate([a.features, b.features, c.features]), a.feature_backend, a.caption_backend)
    ref, _ = compress_map(object_map=union, codec=codec)
    dec_g = decode_container(grown.with_codec(codec), 8)
    dec_u = decode_container(from_bytes(ref).with_codec(codec), 8)
    np.testing.assert_array_equal(dec_g.ids, np.arange(1, 3 * n + 1))
    np.testing.assert_array_equal(dec_g.vectors, dec_u.vectors)
    np.testing.assert_allclose(dec_g.centroids, dec_u.centroids, atol=1e-9)
    # a re-observation of place b (jittered by 10 cm, within the 0.5 m radius) updates its records in place
    _moved(omap, 100.0, jitter=0.1, seed=3).save(tmp_path / "again")
    s3 = append_map(to=box, map_dir=tmp_path / "again", codec=codec)
    after = from_bytes(box.read_bytes())
    assert (s3.appended, s3.updated, s3.objects) == (0, n, 3 * n)
    assert [r.id for r in after.records] == [r.id for r in grown.records]
    assert _raw(after.records[:n]) == _raw(grown.records[:n]) and _raw(after.records[2 * n:]) == _raw(grown.records[2 * n:])
    assert _raw(after.records[n:2 * n]) != _raw(grown.records[n:2 * n])
    with pytest.raises(UsageError, match="shared"):  # a container with its own codec cannot grow without a refit
        own = tmp_path / "own.ssrz"
        compress_map(object_map=a, method="pca-image", dims=[4, 8, 16], out=own)
        append_map(to=own, map_dir=tmp_path / "m0", codec=codec)


def test_append_with_llmzip_captions_decodes_the_union_in_container_order(tmp_path):
    """With a method that stores captions, the appended container's captions (an LLMZip stream depends on the
    captions coded beside it) decode to the old captions, the re-observed ones replaced, the new ones after."""
    from ssrloc.compression.maps import decode_captions
    from ssrloc.experiments.localize import caption_codec

    rng = np.random.default_rng(4)
    maps = []
    for seed in (100, 101):
        p = tmp_path / f"t{seed}"
        _map(rng, 60, seed, captions=True).save(p)
        maps.append(p)
    train_codec(maps=maps, method="pca-image+llmzip", dims=[8], bits=8, out=tmp_path / "t.ssrc")
    codec = read_codec(tmp_path / "t.ssrc")
    a = _map(rng, 12, 0, captions=True)
    b = _moved(_map(rng, 11, 1, captions=True), 50.0)
    again = ObjectMap([MapObject(o.id, "a re-observed " + o.caption[2:], o.centroid, o.extent, o.n_detections)
                       for o in a.objects[:5]], a.features[:5].copy(), a.feature_backend, a.caption_backend)
    b.save(tmp_path / "b")
    again.save(tmp_path / "again")
    box = tmp_path / "t.ssrz"
    compress_map(object_map=a, codec=codec, out=box)
    s1 = append_map(to=box, map_dir=tmp_path / "b", codec=codec)
    s2 = append_map(to=box, map_dir=tmp_path / "again", codec=codec)
    assert (s1.appended, s1.updated, s2.appended, s2.updated, s2.objects) == (11, 0, 0, 5, 23)
    c = from_bytes(box.read_bytes()).with_codec(codec)
    want = [o.caption for o in again.objects] + a.captions[5:] + b.captions
    assert decode_captions(c, caption_codec(c)) == want
