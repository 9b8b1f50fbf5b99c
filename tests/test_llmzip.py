"""LLMZip with the real offline SmolLM2-135M: exact round trips, determinism across processes and thread
counts, size against the ideal code length, and corruption detection."""

import json
import subprocess
import sys

import numpy as np
import pytest

from ssrloc import CodecError
from ssrloc.compression import load_text_codec
from ssrloc.compression.llmzip import CHECKSUM_BYTES
from ssrloc.core.truth import SceneTruth, TruthObject
from ssrloc.core.types import SceneKind

SPECIAL = ["", "a", " ", "\t", "  leading and trailing  ", "tabs\tinside\tthe\ttext", "repeat " * 34,
           "Ein grüner Stuhl steht neben dem Fenster.", "Une chaise bleue près de la fenêtre, très élégante.",
           "一把红色的木椅子放在桌子旁边。", "A lamp 💡 next to a plant 🌱!", "line one\nline two\n", "x" * 120,
           "Mixed: 3.14159, [brackets], {braces} & <angles> — dashes…"]


def _captions(n, seed=0):
    from ssrloc.core.vocabulary import COLOURS, INDOOR_CLASSES, MATERIALS
    from ssrloc.mapping.captions import SimCaptioner

    rng = np.random.default_rng(seed)

    objs = [{"id": i + 1, "class": c, "colour": str(rng.choice(sorted(COLOURS))), "material": str(rng.choice(MATERIALS))}
            for i, c in enumerate(sorted(INDOOR_CLASSES))]
    from ssrloc.mapping.captions import View

    cap = SimCaptioner(SceneTruth(SceneKind.REPLICA, 0, ("map",), tuple(
        TruthObject(o["id"], o["class"], o["colour"], o["material"], "plain", np.zeros(4), np.zeros(3), np.ones(3),
                    np.zeros(3), 0.0) for o in objs)))
    return [cap.caption_view(View(int(rng.integers(len(objs))) + 1, int(rng.integers(100, 5000)),
                                  float(rng.uniform(0.5, 8)), bool(rng.random() < 0.2)), rng) for _ in range(n)]


@pytest.fixture(scope="module")
def fast_codec():
    return load_text_codec("llmzip", block=64)


def test_round_trip_varied_captions(fast_codec):
    """Every special case and 12 scene captions, exactly, in one lockstep block (the 1000-caption version is marked
    slow). A step's forward costs about the same for 2 rows as for 26 (150 vs 250 ms here: the weights are read
    once a step), so one block of 36 steps (the longest text, "repeat " x 34: past the check every 32 tokens)
    is cheaper than the short rows' 30 steps plus the long ones' 51 apart."""
    texts = SPECIAL + _captions(12, seed=7)
    assert max(map(len, map(fast_codec.tokens, texts))) > fast_codec.cfg.check_every
    assert fast_codec.decode_many(fast_codec.encode_many(texts)) == texts


@pytest.mark.slow
def test_round_trip_1000_varied_captions(fast_codec):
    texts = SPECIAL + _captions(1000 - len(SPECIAL))
    assert len(texts) >= 1000
    streams = fast_codec.encode_many(texts)
    assert fast_codec.decode_many(streams) == texts


def test_batched_coder_round_trips_and_a_decoder_batching_otherwise_is_never_wrong(llmzip):
    """All lockstep blocks of >= 8 captions advance in one forward: 16 + 9 captions (the last block runs in the
    batch) and 16 + 3 (a last block of < 8 runs alone, so it codes exactly what the first, block-at-a-time coder
    coded). Every stream decodes, one caption decodes with only its batch (decode_at), and a decoder that batches
    differently from the encoder (the 9-caption block alone) gets the right texts or a CodecError, never a wrong
    text. The first six words of each caption (at most 10 tokens; their first sentences 13): what is tested is how blocks
    batch, and a block runs to its longest text (whole captions: test_round_trip_*)."""
    from reference_llmzip import encode_blockwise

    assert llmzip._groups(25) == [[(0, 16), (16, 25)]]  # one forward for both blocks
    for n in (25, 19):
        texts = [" ".join(t.split()[:6]) for t in _captions(n, seed=21 + n)]
        streams = llmzip.encode_many(texts)
        assert llmzip.decode_many(streams) == texts
        if n == 19:
            assert llmzip.decode_at(streams, n - 1) == texts[-1] and llmzip.decode_at(streams, 0) == texts[0]
            assert streams[16:] == encode_blockwise(llmzip, texts[16:])
        else:
            try:
                assert llmzip.decode_many(streams[16:]) == texts[16:]
            except CodecError as e:
                assert "checksum" in str(e) or "corrupt" in str(e)


def test_batches_are_at_most_batch_blocks_blocks_and_a_small_last_block_runs_alone(llmzip):
    b = [(s, s + 16) for s in range(0, 160, 16)]
    assert llmzip._groups(163) == [b[0:4], b[4:8], b[8:10], [(160, 163)]]
    assert llmzip._groups(169) == [b[0:4], b[4:8], b[8:10] + [(160, 169)]]
    assert llmzip._groups(5) == [[(0, 5)]]


def test_any_corrupt_stream_costs_a_bounded_number_of_lm_steps(llmzip):
    """Random streams of any length (up to the 65 535 bytes a record can hold) are refused within 4 LM steps
    (with probability 255/256 each; 32 with 1 - 2^-16): the first in-stream check follows the 4th token, then one
    every 32 tokens (each passes a corrupt stream with probability 1/256). Without the early check a 12-byte
    garbage stream runs ~16 steps (until it overruns its data), a long one 32; without any, 1024."""
    rng = np.random.default_rng(9)
    steps = []
    for n in (12, 14, 20, 300, 4000, 65535):
        for _ in range(3):
            before = llmzip.lm_steps
            with pytest.raises(CodecError):
                llmzip.decode(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
            steps.append(llmzip.lm_steps - before)
    assert max(steps) <= 32 and sorted(steps)[len(steps) // 2] <= 4, steps


def test_single_encode_decode(llmzip):
    for t in ["A brown wooden table.\nIt stands near the wall.", "", "日本語のテキスト 🎉"]:
        assert llmzip.decode(llmzip.encode(t)) == t


def test_a_stream_must_be_the_coders_own_stream_of_its_text(llmzip):
    """The right text with a byte appended decodes its text and its checksum passes: the canonical-stream check
    (a shadow encoder of the decoded symbols) is what refuses it."""
    s = llmzip.encode("A brown wooden table.")
    with pytest.raises(CodecError, match="own stream"):
        llmzip.decode(s + b"\x00")


@pytest.mark.slow
def test_decode_in_fresh_process_with_other_thread_count(llmzip, tmp_path):
    import torch

    texts = _captions(20, seed=3) + SPECIAL[:5]
    streams = llmzip.encode_many(texts)
    (tmp_path / "s.json").write_text(json.dumps([s.hex() for s in streams]))
    other = 1 if torch.get_num_threads() != 1 else 2
    code = (
        "import json, sys, torch\n"
        f"torch.set_num_threads({other})\n"
        "from ssrloc.compression import load_text_codec\n"
        "from ssrloc import CodecError\n"
        f"streams = [bytes.fromhex(h) for h in json.load(open({str(tmp_path / 's.json')!r}))]\n"
        "try:\n    out = load_text_codec('llmzip').decode_many(streams)\n    print(json.dumps({'ok': out}))\n"
        "except CodecError as e:\n    print(json.dumps({'codec_error': str(e)}))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res.get("ok") == texts or "codec_error" in res
    assert "ok" in res  # coding pins its own thread count, so the ambient count does not matter


def test_the_lm_cache_gives_the_gguf_models_streams_and_refuses_tampered_weights(llmzip, tmp_path):
    """The de-quantized SmolLM2 cached once per machine: loaded back it codes the same bytes as the model
    de-quantized from the GGUF file; a cache whose weights do not hash to its manifest is not used."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from ssrloc.compression.llmzip import LLMZip
    from ssrloc.compression.lm import CausalLM, _load_cached, _write_cache

    lm = llmzip.lm
    folder = tmp_path / "lm"
    _write_cache(folder, lm.tokenizer, lm.model)
    tok, model = _load_cached(folder, torch, AutoTokenizer, AutoModelForCausalLM)
    texts = [t.split("\n")[0] for t in _captions(6, seed=11)]  # any texts: the same bytes is what is tested
    cached = LLMZip(CausalLM(lm.name, model.eval(), tok, lm.fingerprint), llmzip.cfg)
    assert cached.encode_many(texts) == llmzip.encode_many(texts)
    with open(folder / "model.safetensors", "r+b") as f:  # one bit of the last weight
        f.seek(-3, 2)
        b = f.read(1)[0]
        f.seek(-3, 2)
        f.write(bytes([b ^ 0x10]))
    assert _load_cached(folder, torch, AutoTokenizer, AutoModelForCausalLM) is None


def test_numba_kernels_leave_torchs_thread_count_alone():
    """A fresh process codes at 1 torch thread on this 2-core machine: the interval kernel's first parallel launch
    must not reset OpenMP's thread count (numba's OpenMP layer did: the first coding call of a process then ran
    its forwards at numba's count and its streams differed from every later call's)."""
    code = ("import json, numpy as np, torch, numba\n"
            "torch.ones(512, 512) @ torch.ones(512, 512)\n"  # OpenMP's pool up, as loading the LM leaves it
            "torch.set_num_threads(1)\n"
            "from ssrloc.compression.llmzip import intervals\n"
            "lo, hi = intervals(np.full((4, 10), 0.1), np.array([0, 3, 9, -1]), 16)\n"
            "print(json.dumps([torch.get_num_threads(), numba.threading_layer(), lo.tolist(), hi.tolist()]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    threads, layer, lo, hi = json.loads(r.stdout.strip().splitlines()[-1])
    assert (threads, layer) == (1, "workqueue")
    # 10 symbols of p = 0.1 at 2^16: each floor(0.1 (65536 - 10)) + 1 = 6553, the remainder (6) to symbol 0
    assert lo == [0, 6559 + 2 * 6553, 6559 + 8 * 6553, 0]
    assert hi == [6559, 6559 + 3 * 6553, 65536, 0]


@pytest.mark.slow
def test_decoder_with_other_coding_threads_is_exact_or_codec_error(llmzip):
    texts = _captions(8, seed=4)
    streams = llmzip.encode_many(texts)
    other = load_text_codec("llmzip", threads=1 if llmzip.cfg.threads != 1 else 2)
    assert other.identity != llmzip.identity  # a container refuses it before decoding
    try:
        assert other.decode_many(streams) == texts
    except CodecError:
        pass


def test_size_close_to_ideal_code_length(llmzip):
    texts = _captions(32, seed=5)
    streams = llmzip.encode_many(texts)
    ideal_bytes = llmzip.ideal_bits(texts) / 8
    actual = np.array([len(s) - CHECKSUM_BYTES for s in streams])
    # the in-stream checks: exactly 8 bits each (here one per caption: every caption is < 32 tokens)
    checks = np.array([sum(llmzip._check_follows(c, c == len(tk)) for c in range(1, len(tk) + 1))
                       for tk in map(llmzip.tokens, texts)])
    assert (checks == 1).all()
    # WNC coder: <= 2 termination bits + byte padding -> within 1 B of ideal on average
    assert actual.mean() <= ideal_bytes.mean() + checks.mean() + 1.0, (actual.mean(), ideal_bytes.mean())
    raw = np.mean([len(t.encode()) for t in texts])
    assert actual.mean() + CHECKSUM_BYTES < raw / 3


@pytest.mark.slow
def test_flipped_bits_and_truncation_never_give_wrong_text(llmzip):
    rng = np.random.default_rng(0)
    text = "A grey fabric sofa.\nIt is placed in the corner of the room."
    s = llmzip.encode(text)
    bad = []
    for i in rng.choice(len(s), 12, replace=False):  # 12 single-bit flips at random positions
        b = bytearray(s); b[int(i)] ^= 1 << int(rng.integers(8)); bad.append(bytes(b))
    bad += [s[:n] for n in range(len(s))]  # every truncation
    for b in bad:
        try:
            out = llmzip.decode(b)
        except CodecError:
            continue
        assert out == text  # only a change in bits the coder never reads may decode, and then exactly


def test_reference_codecs_round_trip():
    for name in ("raw", "zlib", "brotli", "zstd"):
        c = load_text_codec(name)
        for t in SPECIAL:
            assert c.decode(c.encode(t)) == t
        if name != "raw":
            with pytest.raises(CodecError):
                c.decode(b"\x00garbage\xff")


def test_text_embedder_offline(embedder):
    e = embedder.embed(["a red chair", "a red chair", "a blue car"])
    assert e.shape == (3, 384) and e.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1, atol=1e-5)
    assert e[0] @ e[1] > 0.999 and e[0] @ e[2] < 0.9


def test_captions_coded_under_other_float_kernels_are_refused_naming_both_not_called_corrupt(llmzip, tmp_path, rng):
    """A container's LLMZip captions decode only under the float kernels that coded them. Decoded in a process of
    another kernel family (ATEN_CPU_CAPABILITY=default here, what torch runs on a CPU without AVX2), the container
    used to be reported as corrupt; now it is refused before any token, naming both families."""
    import os

    import torch

    from helpers import synthetic_map
    from ssrloc.compression import read_container
    from ssrloc.experiments.compress import compress_map

    here = torch.backends.cpu.get_cpu_capability()
    if here == "DEFAULT":
        pytest.skip("this CPU runs torch's default kernels already: no other family to decode under")
    omap = synthetic_map(rng, 12, 0, captions=True)
    compress_map(object_map=omap, method="pca-image+llmzip", dims=[4], out=tmp_path / "c.ssrz")
    assert read_container(tmp_path / "c.ssrz").header["text_codec_kernels"] == llmzip.kernels
    r = subprocess.run([sys.executable, "-m", "ssrloc.cli", "inspect", str(tmp_path / "c.ssrz"), "--quiet"],
                       capture_output=True, text=True, timeout=300, env=dict(os.environ, ATEN_CPU_CAPABILITY="default"))
    assert r.returncode == 1, r.stderr
    err = r.stderr.strip()
    assert f"coded under {llmzip.kernels}" in err and "DEFAULT" in err and "corrupt (" not in err, err
    ok = subprocess.run([sys.executable, "-m", "ssrloc.cli", "inspect", str(tmp_path / "c.ssrz"), "--quiet"],
                        capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0 and "captions decoded and checked" in ok.stdout, ok.stderr


def test_an_evals_caption_cache_keeps_streams_across_processes_and_rejects_a_torn_file(llmzip, tmp_path):
    """eval's cache keeps a caption set's LLMZip streams on disk (by codec identity, float kernels and the captions):
    a new process's cache finds them without coding (encodes 0) and gets the same bytes; a torn file is coded
    again and rewritten whole."""
    from ssrloc.experiments.localize import CaptionCache

    texts = ["a red office chair", "a wooden desk by the window", "a potted plant"]
    first = CaptionCache(folder=tmp_path)
    streams = first.encode(llmzip, texts)
    assert first.encodes == 1 and llmzip.decode_many(streams) == texts
    (kept,) = list((tmp_path / "streams").glob("*.json"))
    again = CaptionCache(folder=tmp_path)
    assert again.encode(llmzip, texts) == streams and again.encodes == 0
    kept.write_text(kept.read_text()[:7])
    torn = CaptionCache(folder=tmp_path)
    assert torn.encode(llmzip, texts) == streams and torn.encodes == 1
    assert CaptionCache(folder=tmp_path).encode(llmzip, texts) == streams  # rewritten whole
    other = CaptionCache(folder=tmp_path)
    other.encode(llmzip, texts[:2])  # another caption set: its own file
    assert other.encodes == 1 and len(list((tmp_path / "streams").glob("*.json"))) == 2
