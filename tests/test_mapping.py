import json

import numpy as np
import pytest

from ssrloc import BackendError, MapError, UsageError
from ssrloc.mapping import MapperConfig, ObjectMap, ObjectMapper, make_caption_backend, make_feature_backend
from ssrloc.mapping.captions import unify_captions
from ssrloc.mapping.features import EfficientNetFeatures
from ssrloc.mapping.mapper import Observation
from ssrloc.mapping.segment import Detection
from ssrloc.scenes import load_dataset


def _obs(points, feature, frame=0, gt=1):
    """A world-frame detection of `points` with `feature` (the mapper's input)."""
    mask = np.zeros((4, 4), bool); mask[0, 0] = True
    return Observation(frame, Detection(mask, (0, 0, 1, 1), gt), points, feature.astype(np.float32), len(points))


def _box_points(center, size, rng, n=6000):
    return center + (rng.random((n, 3)) - 0.5) * size


def test_fusion_of_ten_views_is_count_weighted_mean(rng):
    cfg = MapperConfig(min_detections=1, merge_every=0)
    m = ObjectMapper(cfg)
    base = rng.standard_normal(64); base /= np.linalg.norm(base)
    feats, clouds = [], []
    for v in range(10):
        f = base + 0.03 * rng.standard_normal(64); f /= np.linalg.norm(f)
        pts = _box_points(np.array([1.0, 2.0, 0.5]) + 0.01 * v, 0.4, rng)
        feats.append(f); clouds.append(pts)
        m.add([_obs(pts, f, v)])
    assert len(m.objects) == 1 and m.objects[0].n == 10
    expect = np.mean(feats, 0); expect /= np.linalg.norm(expect)
    np.testing.assert_allclose(m.objects[0].feature, expect, atol=1e-6)
    union = np.vstack(clouds)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(m.objects[0].points).query(union)
    assert d.max() <= m.voxel_m * np.sqrt(3)  # every input point is within one voxel of the fused cloud
    lo, hi = m.objects[0].box
    assert np.all(lo <= union.min(0) + m.voxel_m) and np.all(hi >= union.max(0) - m.voxel_m)


def test_two_identical_class_objects_side_by_side_stay_two(rng):
    m = ObjectMapper(MapperConfig(min_detections=1))
    f = rng.standard_normal(64); f /= np.linalg.norm(f)  # identical appearance
    for v in range(6):
        m.add([_obs(_box_points(np.array([0.0, 0, 0.4]), 0.45, rng), f, v, 1),
               _obs(_box_points(np.array([0.55, 0, 0.4]), 0.45, rng), f, v, 2)])
    assert len(m.objects) == 2
    assert sorted(o.gt_ids.most_common(1)[0][0] for o in m.objects) == [1, 2]


def test_default_replica_mapping_quality(default_replica):
    """The 90-object room through the noisy detector, depth and features: measured recovered 0.976, spurious
    0.146, median centroid error 0.10 m (seed 0)."""
    _, omap, s = default_replica
    assert s.recovered >= 0.90
    assert s.spurious <= 0.15
    assert s.median_centroid_error_m <= 0.15


def test_default_kitti_mapping_quality(default_kitti):
    """The 500 m street with stereo-like depth (σ ~ z²): measured recovered 0.90, median centroid error 1.6 m with the
    rooms' sensor; with the street sensor v3 (issue 50, stop 66) recovered 0.849. The street's sim sensor now errs about as
    confidently as lite0 does, and the mapper's association follows the features: on the 10 unseen streets of
    docs/real-sensor lite0's maps recover 0.760 of the observable objects, v3's 0.783, v2's 0.794."""
    _, omap, s = default_kitti
    assert s.recovered >= 0.80
    assert s.median_centroid_error_m <= 2.5


def test_objectmap_round_trip_and_bad_folders(default_replica, tmp_path):
    _, omap, _ = default_replica
    omap.save(tmp_path / "m")
    back = ObjectMap.load(tmp_path / "m")
    np.testing.assert_array_equal(back.features, omap.features)
    assert back.captions == omap.captions
    (tmp_path / "m" / "features.safetensors").unlink()
    with pytest.raises(MapError, match="features.safetensors: missing"):
        ObjectMap.load(tmp_path / "m")
    # features from another run (a mixed or half-written map) -> refused by checksum
    from safetensors.numpy import save_file

    fpath, jpath = tmp_path / "m" / "features.safetensors", tmp_path / "m" / "objects.json"
    save_file({"features": omap.features[:-1]}, str(fpath))
    with pytest.raises(MapError, match="does not belong to objects.json"):
        ObjectMap.load(tmp_path / "m")

    def rehash():  # a consistent folder again, so the next check is reached
        import hashlib

        meta = json.loads(jpath.read_text())
        meta["features_sha256"] = hashlib.sha256(fpath.read_bytes()).hexdigest()
        jpath.write_text(json.dumps(meta))

    rehash()
    with pytest.raises(MapError, match="feature rows for"):
        ObjectMap.load(tmp_path / "m")
    # dimension mismatch against objects.json
    save_file({"features": np.zeros((len(omap), 7), np.float32)}, str(fpath))
    rehash()
    with pytest.raises(MapError, match="feature dimension 7"):
        ObjectMap.load(tmp_path / "m")


def test_unknown_backends_are_named():
    with pytest.raises(BackendError, match="^features: unknown feature backend 'clip-xl'"):
        make_feature_backend("clip-xl")
    with pytest.raises(BackendError, match="^captions: unknown caption backend 'gpt'"):
        make_caption_backend("gpt")
    with pytest.raises(BackendError, match="cannot load offline"):
        make_feature_backend("hf:/nonexistent/model")


def test_unify_captions_majority():
    assert unify_captions(["A red chair.\nx", "A blue chair.\ny", "A red chair.\nz", "A red chair.\nz"]) == "A red chair.\nz"
    assert unify_captions([]) == ""


def test_sim_features_have_cnn_like_structure(default_replica):
    """Clean features: look-alikes (same group) closer than other instances of the class, closer than other
    classes; every pair shares a common part (real CNN features of object crops are far from orthogonal)."""
    root, omap, _ = default_replica
    truth = load_dataset(root).truth
    fb = make_feature_backend("sim", truth)
    objs = truth.objects
    pairs = [(a, b) for i, a in enumerate(objs) for b in objs[i + 1:]]
    cos = lambda a, b: float(fb.clean_feature(a.id) @ fb.clean_feature(b.id))  # noqa: E731
    look = [cos(a, b) for a, b in pairs if a.group and a.group == b.group]
    same_cls = [cos(a, b) for a, b in pairs if a.cls == b.cls and not (a.group and a.group == b.group)]
    other = [cos(a, b) for a, b in pairs if a.cls != b.cls]
    assert np.mean(look) > np.mean(same_cls) + 0.05 > np.mean(other) + 0.1
    assert np.mean(other) > 0.3



def test_sim_viewpoint_response_of_the_look(default_replica):
    """w_view_look: the viewpoint answer of an object's own shape. Two look-alikes seen from the same side move
    together, two same-class objects of other looks do not; at 0 (every kind's sensor before) the features are
    the sensor's without the term, bit for bit."""
    from dataclasses import replace

    from ssrloc.mapping import make_segmenter
    from ssrloc.mapping.features import SimFeatureConfig, SimFeatures

    root, _, _ = default_replica
    truth = load_dataset(root).truth
    base = SimFeatureConfig()
    plain, off = SimFeatures(truth, base), SimFeatures(truth, replace(base, w_view_look=0.0))
    on = SimFeatures(truth, replace(base, w_view_look=2.0))
    objs = truth.objects
    look = next((a, b) for i, a in enumerate(objs) for b in objs[i + 1:] if a.group and a.group == b.group)
    other = next((a, b) for i, a in enumerate(objs) for b in objs[i + 1:]
                 if a.cls == b.cls and not (a.group and a.group == b.group))
    cam = np.array([0.0, 0.0, 1.0, 0.0])

    def moved(fb, o, az):  # the nuisance at azimuth az minus at 0: how the feature moves with viewpoint
        vl = fb._view_look.get(o.id)
        return (fb._nuisance(o.cls, az, 2.0, 1.0, 0.0, cam, vl) - fb._nuisance(o.cls, 0.0, 2.0, 1.0, 0.0, cam, vl))

    cosine = lambda u, v: float(u @ v / np.linalg.norm(u) / np.linalg.norm(v))  # noqa: E731
    for fb in (plain, off):  # the class response only: look-alikes and other looks of a class move alike
        assert cosine(moved(fb, look[0], 1.5), moved(fb, look[1], 1.5)) == pytest.approx(1.0, abs=1e-9)
    assert cosine(moved(on, look[0], 1.5), moved(on, look[1], 1.5)) == pytest.approx(1.0, abs=1e-9)
    assert cosine(moved(on, other[0], 1.5), moved(on, other[1], 1.5)) < 0.8
    assert not off._view_look and len(on._view_look) == len(objs)
    seq = load_dataset(root).traversals["map"]
    dets = make_segmenter("gt")(seq[4])
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    np.testing.assert_array_equal(plain.extract(seq[4], dets, rng_a), off.extract(seq[4], dets, rng_b))


def test_sim_shape_term_of_the_look(default_replica):
    """w_shape: a vector per look. Look-alikes share it exactly, so their clean features (nearly alike already) stay
    as close; two objects of one class and other looks draw apart; at 0 (the rooms' sensor) the features are the
    sensor's without the term, bit for bit."""
    from dataclasses import replace

    from ssrloc.mapping import make_segmenter
    from ssrloc.mapping.features import SimFeatureConfig, SimFeatures

    root, _, _ = default_replica
    truth = load_dataset(root).truth
    base = SimFeatureConfig()
    plain, off, on = (SimFeatures(truth, replace(base, w_shape=w)) for w in (base.w_shape, 0.0, 1.5))
    objs = truth.objects
    look = [(a, b) for i, a in enumerate(objs) for b in objs[i + 1:] if a.group and a.group == b.group]
    other = [(a, b) for i, a in enumerate(objs) for b in objs[i + 1:]
             if a.cls == b.cls and not (a.group and a.group == b.group)]
    assert look and other

    def gain(pairs):  # mean change of the clean features' cosine with the term on
        return float(np.mean([on.clean_feature(a.id) @ on.clean_feature(b.id)
                              - off.clean_feature(a.id) @ off.clean_feature(b.id) for a, b in pairs]))
    assert gain(look) > -1e-3 and gain(other) < -0.05
    for o in objs:  # the shape part of the clean feature is its look's: equal within a group, not across
        assert np.linalg.norm(on._clean[o.id] - off._clean[o.id]) == pytest.approx(1.5, abs=1e-6)
    a, b = look[0]
    np.testing.assert_allclose(on._clean[a.id] - off._clean[a.id], on._clean[b.id] - off._clean[b.id], atol=1e-6)
    a, b = other[0]
    shape_a, shape_b = on._clean[a.id] - off._clean[a.id], on._clean[b.id] - off._clean[b.id]
    assert abs(shape_a @ shape_b) / 1.5**2 < 0.3  # two looks: two (near-orthogonal) shape vectors
    seq = load_dataset(root).traversals["map"]
    dets = make_segmenter("gt")(seq[4])
    np.testing.assert_array_equal(plain.extract(seq[4], dets, np.random.default_rng(3)),
                                  off.extract(seq[4], dets, np.random.default_rng(3)))


def test_efficientnet_features_real_cnn(small_replica, rng):
    """The three offline backbones: 1280-d unit rows, deterministic, and three different networks (same crops,
    features of one instance agree better with each other than with another class's)."""
    from ssrloc.mapping import make_segmenter
    from ssrloc.scenes import load_dataset

    _, root = small_replica
    f = load_dataset(root).traversals["map"][2]
    dets = make_segmenter("gt")(f)
    out = {}
    for variant, size in (("lite0", 224), ("lite1", 240), ("lite2", 260)):
        fb = make_feature_backend(f"efficientnet-{variant}")
        assert fb.name == f"efficientnet-{variant}" and fb.size == size
        x = fb.extract(f, dets, rng)
        assert x.shape == (len(dets), 1280) and x.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1, atol=1e-5)
        np.testing.assert_allclose(fb.extract(f, dets, rng), x, atol=1e-6)  # deterministic
        out[variant] = x
    assert np.abs(out["lite0"] - out["lite1"]).max() > 0.05 and np.abs(out["lite1"] - out["lite2"]).max() > 0.05
    with pytest.raises(BackendError, match="efficientnet-lite0, efficientnet-lite1"):
        EfficientNetFeatures("lite7")


def test_folded_efficientnet_is_the_package_network(rng):
    """The mapper's CNN (batch norms folded into the convolutions, channels-last) computes the package module's
    `extract_features` + mean for all three variants: within 1e-4 on inputs of scale 1 (features of norm ~5)."""
    import torch

    from ssrloc.mapping.features import _efficientnet, _folded_efficientnet

    for variant, size in (("lite0", 224), ("lite1", 240), ("lite2", 260)):
        package, _, _ = _efficientnet(variant)
        x = torch.from_numpy(rng.standard_normal((2, 3, size, size)).astype(np.float32))
        with torch.inference_mode():
            want = package.extract_features(x).mean(dim=(2, 3)).numpy()
            got = _folded_efficientnet(package, torch)(x.contiguous(memory_format=torch.channels_last)).numpy()
        assert np.abs(want).max() > 1.0
        np.testing.assert_allclose(got, want, atol=1e-4, rtol=0)




def test_onnxruntime_efficientnet_is_the_package_network(rng):
    """The CPU default engine (the folded network exported to ONNX, run by ONNX Runtime) computes the package
    module's features for all three variants (within 1e-5 on unit rows), a crop's feature is the same bit for bit
    whatever crops share its batch, the identity names the engine, and a wrong engine is refused by name."""
    from ssrloc.mapping.features import _efficientnet

    crops = [rng.integers(0, 256, (int(rng.integers(16, 140)), int(rng.integers(16, 140)), 3), dtype=np.uint8)
             for _ in range(5)]
    for variant in ("lite0", "lite1", "lite2"):
        ort = EfficientNetFeatures(variant, engine="onnxruntime")
        eager = EfficientNetFeatures(variant, engine="torch")
        assert ort.engine == "onnxruntime" and ":onnxruntime-" in ort.identity and ":torch-" in eager.identity
        package = _efficientnet(variant)[0]
        eager.model = lambda x, p=package: p.extract_features(x.contiguous()).mean(dim=(2, 3))
        got = ort.embed_crops(crops)
        np.testing.assert_allclose(got, eager.embed_crops(crops), atol=1e-5, rtol=0)
        assert np.array_equal(ort.embed_crops(crops[3:4])[0], got[3])  # batch-independent, bit for bit
    with pytest.raises(UsageError, match="engine"):
        EfficientNetFeatures("lite0", engine="tensorrt")
def test_cached_cnn_features_are_the_computed_ones(tmp_path, small_replica, rng):
    """CachedFeatures: a second extraction of the same frame and boxes reads the very numbers the first computed;
    other boxes or another frame are computed; a corrupt or wrongly shaped file is computed again (and replaced);
    a half-written temporary is never read; a read-only cache still gives the features."""
    from ssrloc.mapping import make_segmenter
    from ssrloc.mapping.features import CachedFeatures
    from ssrloc.scenes import load_dataset

    _, root = small_replica
    seq = load_dataset(root).traversals["map"]
    f, g = seq[2], seq[5]
    dets = make_segmenter("gt")(f)
    fb = make_feature_backend("efficientnet-lite0", cache=tmp_path / "feat")
    assert isinstance(fb, CachedFeatures) and fb.identity.startswith("efficientnet-lite0:")
    x = fb.extract(f, dets, rng)
    files = list((tmp_path / "feat").rglob("*.npy"))
    assert (fb.hits, fb.misses) == (0, 1) and len(files) == 1
    again = make_feature_backend("efficientnet-lite0", cache=tmp_path / "feat")
    np.testing.assert_array_equal(again.extract(f, dets, rng), x)
    assert (again.hits, again.misses) == (1, 0)
    np.testing.assert_allclose(fb.inner.extract(f, dets, rng), x, atol=1e-6)  # the uncached numbers
    again.extract(f, dets[:-1], rng)
    again.extract(g, dets, rng)
    assert again.misses == 2 and len(list((tmp_path / "feat").rglob("*.npy"))) == 3
    files[0].write_bytes(b"\x93NUMPY truncated")
    (files[0].parent / f".{files[0].stem}.abc.tmp").write_bytes(b"half")
    np.testing.assert_array_equal(again.extract(f, dets, rng), x)
    assert again.misses == 3 and np.load(files[0]).shape == x.shape
    np.save(files[0], x[:1])  # a feature of the wrong shape
    np.testing.assert_array_equal(again.extract(f, dets, rng), x)
    assert again.misses == 4
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        blocked = make_feature_backend("efficientnet-lite0", cache=ro / "feat")
        np.testing.assert_array_equal(blocked.extract(f, dets, rng), x)
    finally:
        ro.chmod(0o700)


def test_sim_sensor_settings_are_checked_and_read_per_kind(tmp_path):
    """The sim sensor's weights are a profile section: a bad value is a UsageError naming it; a TOML
    `[kitti.sensor]` table changes the street sensor and no other kind's."""
    from ssrloc.experiments.profile import DEFAULT_PROFILES, Settings
    from ssrloc.core.types import SceneKind
    from ssrloc.mapping.features import SimFeatureConfig

    with pytest.raises(UsageError) as e:
        SimFeatureConfig(noise=-1.0)
    assert e.value.param == "noise"
    with pytest.raises(UsageError, match="exceed dim"):
        SimFeatureConfig(dim=64, nuisance_dims=40, context_dims=40)
    toml = tmp_path / "p.toml"
    toml.write_text("[kitti.sensor]\nw_instance = 2.5\n")
    s = Settings(profile_file=toml)
    assert s.resolve(SceneKind.KITTI).sensor.w_instance == 2.5
    assert s.resolve(SceneKind.REPLICA).sensor == DEFAULT_PROFILES[SceneKind.REPLICA].sensor
    toml.write_text("[kitti.sensor]\nw_instance = -2\n")
    with pytest.raises(UsageError, match="w_instance"):
        Settings(profile_file=toml)


def test_a_street_is_mapped_with_the_street_sensor(tmp_path):
    """`map` on a street reads the kitti profile's sensor (not the rooms'), and a TOML `[kitti.sensor]` value is the
    run's: the same detections, other features."""
    from ssrloc.core.types import SceneKind
    from ssrloc.experiments.make_map import map_dataset
    from ssrloc.experiments.make_scene import make_dataset
    from ssrloc.experiments.profile import DEFAULT_PROFILES
    from ssrloc.mapping.features import SimFeatureConfig

    assert DEFAULT_PROFILES[SceneKind.KITTI].sensor != SimFeatureConfig()  # streets have their own
    assert DEFAULT_PROFILES[SceneKind.APARTMENT].sensor not in (SimFeatureConfig(), DEFAULT_PROFILES[SceneKind.KITTI].sensor)
    assert DEFAULT_PROFILES[SceneKind.REPLICA].sensor not in (SimFeatureConfig(), DEFAULT_PROFILES[SceneKind.APARTMENT].sensor)
    assert DEFAULT_PROFILES[SceneKind.BUILDING].sensor == DEFAULT_PROFILES[SceneKind.REPLICA].sensor  # a floor of rooms
    make_dataset(kind="kitti", seed=5, out=tmp_path / "street", length_m=25.0)
    street, _ = map_dataset(dataset=tmp_path / "street", out=None)
    toml = tmp_path / "p.toml"
    toml.write_text("\n".join(["[kitti.sensor]"] + [f"{k} = {v!r}" for k, v in vars(SimFeatureConfig()).items()]) + "\n")
    rooms, _ = map_dataset(dataset=tmp_path / "street", out=None, profile=toml)
    assert len(street) == len(rooms) and len(street) >= 3
    # the same objects; the association reads the features, so a view near two objects may be fused differently (with the
    # street sensor v3, 2026-12-25: one object of 36 moved by 1.3 cm)
    np.testing.assert_allclose([o.centroid for o in street.objects], [o.centroid for o in rooms.objects], atol=0.05)
    cos = np.sum(street.features * rooms.features, axis=1)  # unit rows: the same objects seen by two sensors
    assert cos.mean() < 0.97, cos  # (0.92 on 2026-12-24; the same sensor twice gives exactly 1)


def test_geometric_segmenter_finds_objects(small_replica):
    from ssrloc.mapping import make_segmenter
    from ssrloc.scenes import load_dataset

    _, root = small_replica
    f = load_dataset(root).traversals["map"][2]
    dets = make_segmenter("geometric")(f)
    assert len(dets) >= 2
    # most of each detection lies on a single ground-truth object
    purity = [np.bincount(f.instance_id[d.mask]).max() / d.area for d in dets]
    assert np.median(purity) > 0.6


def test_hf_backends_with_tiny_randomly_initialised_models(tmp_path, small_replica, rng):
    """`hf:` feature and caption backends end to end on tiny, randomly initialised transformers models
    built from a config and saved locally (not pretrained: the outputs are noise; the code path is real)."""
    import torch
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import (GPT2Config, PreTrainedTokenizerFast, ViTConfig, ViTImageProcessor, ViTModel,
                              VisionEncoderDecoderConfig, VisionEncoderDecoderModel)

    torch.manual_seed(0)
    vit_cfg = ViTConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64, image_size=32, patch_size=8)
    ViTModel(vit_cfg).save_pretrained(tmp_path / "vit")
    ViTImageProcessor(size={"height": 32, "width": 32}).save_pretrained(tmp_path / "vit")
    words = ["[PAD]", "[BOS]", "[EOS]", "a", "red", "chair", "table", "blue"]
    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="[PAD]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="[PAD]", bos_token="[BOS]", eos_token="[EOS]")
    dec_cfg = GPT2Config(vocab_size=len(words), n_embd=32, n_layer=1, n_head=2, bos_token_id=1, eos_token_id=2,
                         add_cross_attention=True, is_decoder=True)
    cfg = VisionEncoderDecoderConfig.from_encoder_decoder_configs(vit_cfg, dec_cfg)
    cfg.decoder_start_token_id, cfg.pad_token_id, cfg.eos_token_id = 1, 0, 2
    model = VisionEncoderDecoderModel(cfg)
    model.generation_config.decoder_start_token_id = 1
    model.generation_config.pad_token_id = 0
    model.generation_config.eos_token_id = 2
    model.save_pretrained(tmp_path / "cap")
    fast.save_pretrained(tmp_path / "cap")
    ViTImageProcessor(size={"height": 32, "width": 32}).save_pretrained(tmp_path / "cap")

    from ssrloc.mapping import make_segmenter
    from ssrloc.scenes import load_dataset

    _, root = small_replica
    f = load_dataset(root).traversals["map"][2]
    dets = make_segmenter("gt")(f)
    fb = make_feature_backend(f"hf:{tmp_path / 'vit'}")
    x = fb.extract(f, dets, rng)
    assert x.shape == (len(dets), 32)
    cb = make_caption_backend(f"hf:{tmp_path / 'cap'}")
    caps = cb.caption(f, dets[:3], rng)
    assert len(caps) == 3 and all(isinstance(c, str) for c in caps)
    assert all(set(c.split()) <= set(words) for c in caps)


def test_device_option_names_a_missing_gpu_and_matches_cpu_where_one_exists():
    import torch

    from ssrloc import BackendError, UsageError
    from ssrloc.mapping.features import torch_device

    with pytest.raises(UsageError, match="^device: expected cpu, cuda or cuda:N, got 'gpu0'"):
        torch_device("gpu0")  # a misspelling is a usage error, a missing device a backend one
    if not torch.cuda.is_available():
        with pytest.raises(BackendError, match="no CUDA device"):
            torch_device("cuda")
        pytest.skip("no CUDA device: the cuda path itself runs only where one exists")
    crops = [np.random.default_rng(i).integers(0, 255, (60, 40, 3), dtype=np.uint8) for i in range(4)]
    cpu = EfficientNetFeatures(device="cpu").embed_crops(crops)
    gpu = EfficientNetFeatures(device="cuda").embed_crops(crops)
    assert np.abs(cpu - gpu).max() < 1e-3


def test_the_mappers_fast_geometry_gives_the_reference_answers_exactly(rng):
    """The mapper's compiled nearness counts, its quantile boxes, its one-projection visibility and the detector's
    box-cropped mask morphology give exactly what the plain forms give: cKDTree.query's 'a neighbour strictly
    closer than r' (ties at exactly r included), np.quantile's 2nd / 98th percentiles, each object's visible share
    computed alone, and ndimage's dilation / erosion of the whole frame (masks touching the border included)."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    from ssrloc.mapping.segment import _bbox, _morph

    from ssrloc.mapping.mapper import CameraView, visible_shares
    from ssrloc.mapping.nearness import PointGrid
    from ssrloc.mapping.perception import BOX_QUANTILE, robust_box

    for i in range(300):
        r = float(rng.choice([0.025, 0.05, 0.4]))
        off = rng.uniform(-500, 500, 3)
        p = off + rng.normal(size=(int(rng.integers(1, 800)), 3)) * rng.uniform(0.05, 1.5)
        if i % 2:
            p = np.round(p / 0.025) * 0.025  # voxel-like points: many distances exactly r
        j = rng.integers(0, len(p), 400)
        q = np.concatenate([p[j] + np.eye(3)[rng.integers(0, 3, 400)] * r * rng.choice([-1.0, 1.0], (400, 1)),
                            off + rng.normal(size=(300, 3)) * rng.uniform(0.05, 1.5)])
        d, _ = cKDTree(p).query(q, k=1, distance_upper_bound=r)
        assert PointGrid.build(p, r).count_within(q) == int(np.isfinite(d).sum()), i
        x = p.astype(np.float32) if i % 3 == 0 else p
        box = robust_box(x)
        ref = np.quantile(x, [BOX_QUANTILE, 1 - BOX_QUANTILE], axis=0) if len(x) >= 20 else np.stack([x.min(0), x.max(0)])
        assert box.dtype == ref.dtype and np.array_equal(box, ref), i
    assert PointGrid.build(np.array([[1e6, 0.0, 0.0]]), 0.05) is None  # beyond the packed keys: the tree is used

    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    depth = rng.uniform(0.5, 6.0, (120, 160)) * (rng.random((120, 160)) > 0.1)
    view = CameraView(np.eye(4), K, depth, 8.0)
    objs = [rng.normal([0, 0, 3], 1.5, (int(n), 3)) for n in rng.integers(1, 200, 12)]
    together = visible_shares(np.concatenate(objs), np.array([len(o) for o in objs]), view, 0.15)
    alone = [visible_shares(o, np.array([len(o)]), view, 0.15)[0] for o in objs]
    assert np.array_equal(together, alone) and 0 < together.min() < together.max() < 1

    for i in range(60):
        mask = np.zeros((40, 60), bool)
        r0, c0 = rng.integers(0, 35), rng.integers(0, 55)
        mask[r0:r0 + rng.integers(1, 20), c0:c0 + rng.integers(1, 30)] = True
        mask &= rng.random(mask.shape) > 0.2
        if not mask.any():
            continue
        for k in (-3, -1, 1, 2, 4):
            ref = ndimage.binary_dilation(mask, iterations=k) if k > 0 else ndimage.binary_erosion(mask, iterations=-k)
            assert np.array_equal(_morph(mask, _bbox(mask), k), ref), (i, k)



def test_largest_cluster_keeps_the_component_scipys_labelling_picks(rng):
    """The denoising's union-find over occupied cells keeps the points `scipy.ndimage.label` (26-connectivity on
    the dense grid) would keep — the largest component by points, a tie to the one labelled first — on clouds of
    many small components where ties are common; and leaves a one-component cloud as it is."""
    from scipy import ndimage

    from ssrloc.mapping.perception import largest_cluster, voxel_keys

    def reference(points, voxel):
        idx = voxel_keys(points, voxel)
        idx -= idx.min(0)
        grid = np.zeros(idx.max(0) + 1, bool)
        grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
        lab = labels[idx[:, 0], idx[:, 1], idx[:, 2]]
        sizes = np.bincount(lab)[1:]
        return (points if n <= 1 else points[lab == sizes.argmax() + 1]), n > 1 and (sizes == sizes.max()).sum() > 1

    ties = 0
    for trial in range(300):
        cells = rng.integers(0, int(rng.integers(3, 9)), (int(rng.integers(2, 40)), 3))
        points = (cells + rng.uniform(0.05, 0.95, cells.shape)) * 0.1
        points = np.vstack([points, points[rng.integers(len(points), size=int(rng.integers(0, 5)))]])
        want, tie = reference(points, 0.1)
        got = largest_cluster(points, 0.1)
        assert got.shape == want.shape and np.array_equal(got, want), trial
        ties += tie
    assert ties >= 30, ties  # the tie rule is what is tested
    blob = rng.uniform(0, 0.3, (200, 3))
    assert largest_cluster(blob, 0.1) is blob
