"""The learned image codec (compression/hyperprior.py): exact round trips through the arithmetic coder, rate that
grows with the quality level, deterministic training, detected corruption, the model identity a container checks.
A tiny model (named so) trained for a few dozen steps on the small room's rendered frames keeps this fast; the
default model's rate-quality figures are benchmarks (benchmarks/hyperprior_study.py)."""

from __future__ import annotations

import numpy as np
import pytest

from ssrloc.compression import hyperprior as hp
from ssrloc.core.errors import CodecError, UsageError

TINY = hp.HyperpriorConfig(n=16, m=24, patch=32, batch=8, steps=200, lr=3e-3, data="test-frames")


@pytest.fixture(scope="module")
def frames(small_replica):
    from ssrloc.scenes import load_dataset

    _, data = small_replica
    seq = load_dataset(data).traversal(None, "map")
    return [seq[i].rgb for i in range(0, len(seq), 2)]


@pytest.fixture(scope="module")
def tiny(frames):
    return hp.HyperpriorCodec(TINY, hp.train(TINY, frames))


def _reference(codec, img, quality):
    """What decoding must give: the synthesis of the encoder's own rounded latents."""
    import torch

    y_hat, _ = codec._latents(img, quality)
    with torch.no_grad():
        x = codec.model.g_s(y_hat * codec.model.inv_gain[quality - 1][None, :, None, None])
    return np.round(x[0, :, : img.shape[0], : img.shape[1]].clamp(0, 1).permute(1, 2, 0).numpy() * 255).astype(np.uint8)


def test_round_trip_is_exact_and_bytes_grow_with_quality(tiny, frames):
    img = frames[1]
    crops = [img, img[10:57, 33:130], img[5:6, 7:8], img[:17, :200]]  # whole frame, odd sizes, a single pixel
    for crop in crops:
        sizes = []
        for q in TINY.qualities:
            data = tiny.encode(crop, q)
            out = tiny.decode(data)
            assert out.shape == crop.shape and out.dtype == np.uint8
            np.testing.assert_array_equal(out, _reference(tiny, crop, q))
            sizes.append(len(data))
        if crop.size > 3000:
            assert sizes[-1] > sizes[0], sizes  # the top level spends more bytes than the bottom one
    # and the pixels get closer: mean squared error falls from quality 1 to the top level on the whole frame
    err = [np.mean((tiny.decode(tiny.encode(img, q)).astype(float) - img) ** 2) for q in (1, TINY.qualities[-1])]
    assert err[1] < err[0], err


def _table_bits(codec, img, q) -> float:
    """The ideal code length of an image under the coder's own integer tables (escapes at their exact cost)."""
    y_hat, z_hat = codec._latents(img, q)
    idx = codec._scale_index(z_hat, y_hat.shape[-2:])

    def cost(cum, v, r):
        total = float(cum[-1])
        if -r <= v <= r:
            return -np.log2((cum[v + r + 1] - cum[v + r]) / total)
        n = abs(v) - r
        return -np.log2(1 / total) + 1 + 2 * n.bit_length() - 1

    zq = z_hat[0].numpy().astype(int)
    bits = sum(cost(codec._z_cum[c], int(v), hp.Z_RANGE) for c in range(zq.shape[0]) for v in zq[c].ravel())
    yq = y_hat[0].numpy().astype(int).ravel()
    return bits + sum(cost(codec._y_cum[k], int(v), codec._y_radius[k]) for v, k in zip(yq, idx.ravel()))


def test_coded_bytes_are_the_tables_ideal_length(tiny, frames):
    """The arithmetic code spends what its tables say, to 2 bytes of termination; and the model's own rate
    estimate (its likelihoods at unsnapped scales) is within 25 % of it even for this barely trained model (a
    broken table, or a hyperprior whose scales all sit at the floor, is far off)."""
    for img in (frames[0], frames[3][20:100, 40:200]):
        for q in (1, TINY.qualities[-1]):
            header = 2 + len(hp._varint(img.shape[0])) + len(hp._varint(img.shape[1]))  # quality, h, w, check
            coded = len(tiny.encode(img, q)) - header
            ideal = _table_bits(tiny, img, q) / 8
            assert ideal - 0.01 <= coded <= ideal + 2, (coded, ideal)
            by, bz = tiny.rate_estimate(img, q)
            assert abs(coded - (by + bz) / 8) <= 0.25 * coded, (coded, (by + bz) / 8)


def test_escape_codes_values_beyond_the_table():
    from ssrloc.compression.arith import Decoder, Encoder

    values = [0, 5, 6, 7, 300, -6, -40000, 5, -5]
    radius = 5
    cum = hp._freqs(np.full(2 * radius + 1, 1 / (2 * radius + 1)))
    enc = Encoder()
    for v in values:
        hp.HyperpriorCodec._put(enc, cum, v, radius)
    dec = Decoder(enc.finish())
    assert [hp.HyperpriorCodec._get(dec, cum, radius) for _ in values] == values


def test_training_is_deterministic_and_leaves_global_random_state_alone(frames):
    import torch

    cfg = hp.HyperpriorConfig(n=8, m=8, patch=32, batch=2, steps=5, data="test-frames")
    before = torch.get_rng_state().clone()
    a, b = hp.train(cfg, frames), hp.train(cfg, frames)
    assert torch.equal(before, torch.get_rng_state())
    assert hp.weights_hash(a) == hp.weights_hash(b)
    assert hp.weights_hash(a) != hp.weights_hash(hp.train(hp.HyperpriorConfig(n=8, m=8, patch=32, batch=2, steps=5,
                                                                             seed=1, data="test-frames"), frames))


def test_bad_input_and_corrupt_streams_are_refused(tiny, frames):
    img = frames[0][:40, :60]
    data = tiny.encode(img, 2)
    with pytest.raises(UsageError, match="quality levels"):
        tiny.encode(img, 0)
    with pytest.raises(UsageError, match="uint8"):
        tiny.encode(img.astype(np.float32), 2)
    with pytest.raises(CodecError, match="truncated"):
        tiny.decode(data[:2])
    with pytest.raises(CodecError, match="quality"):
        tiny.decode(bytes([99]) + data[1:])
    bad = bytearray(data)
    bad[3] ^= 0xFF  # the check byte: the recomputed scales no longer hash to it
    with pytest.raises(CodecError, match="scales"):
        tiny.decode(bytes(bad))


def test_the_method_stores_crops_and_checks_the_model_identity(tiny, frames, monkeypatch, tmp_path):
    """`hyperprior` through the method registry: the codec names its model; decoding with another model (another
    config, as another machine's training would be) is refused, naming both."""
    from ssrloc.compression import METHODS, fit

    monkeypatch.setenv("SSRLOC_CACHE", str(tmp_path))
    monkeypatch.setattr(hp, "_TRAINING_IMAGES", lambda cfg, progress: frames)
    method = METHODS["hyperprior"]
    monkeypatch.setattr(type(method), "config", TINY)
    monkeypatch.setitem(hp._LOADED, TINY.key, tiny)
    codec = fit("hyperprior", np.zeros((3, 4), np.float32), None, [1, 3][:1])
    assert hp.words_identity(codec.params["hp.identity"]) == tiny.identity[:4 * hp.ID_WORDS]
    crops = [frames[0][:40, :60], frames[2][30:90, 100:180]]
    blobs = codec.encode_images(crops, 1)
    for crop, out in zip(crops, codec.decode_images(blobs)):
        np.testing.assert_array_equal(out, _reference(tiny, crop, 1))
    other = hp.HyperpriorConfig(n=8, m=8, patch=32, batch=2, steps=3, data="test-frames")
    monkeypatch.setattr(type(method), "config", other)  # this machine now has another model, and not the tiny one
    monkeypatch.delitem(hp._LOADED, TINY.key)
    with pytest.raises(CodecError, match="need model"):
        codec.decode_images(blobs)
    assert hp.model_path(other).exists()  # trained once on a miss and cached by its key
    with pytest.raises(UsageError, match="quality levels"):
        fit("hyperprior", np.zeros((3, 4), np.float32), None, [7])
