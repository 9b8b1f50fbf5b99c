"""Shared codecs (`.ssrc`): fitted once on several maps, referenced by containers by identity; containers
then carry no weights, decode only with their codec, and evaluation refuses the codec's training scenes."""

from __future__ import annotations

import numpy as np
import pytest

from ssrloc import ContainerError, UsageError
from ssrloc.compression import byte_stats, codec_from_bytes, decode_container, from_bytes, read_codec
from ssrloc.compression.container import RECORD_OVERHEAD, Record, text_codec_matches, to_bytes
from ssrloc.experiments.codecs import train_codec
from ssrloc.experiments.compress import compress_map
from ssrloc.experiments.evaluate import evaluate
from ssrloc.mapping import ObjectMap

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
