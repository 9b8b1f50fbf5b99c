"""LLMZip with the real offline SmolLM2-135M: the portable coder (the exact-integer model, `llmzip`) and the float
coder of earlier containers (`llmzip-float`): exact round trips, the same streams under other float kernels, thread
counts and batches in other processes, size against the ideal code length and the float coder's, corruption
detection, and re-coding a float container."""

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


def test_round_trip_varied_captions(llmzip):
    """Every special case and 12 scene captions, exactly (the longest text, "repeat " x 34, runs past the check
    every 32 tokens; the 1000-caption version is marked slow)."""
    texts = SPECIAL + _captions(12, seed=7)
    assert max(map(len, map(llmzip.tokens, texts))) > llmzip.cfg.check_every
    assert llmzip.decode_many(llmzip.encode_many(texts)) == texts


@pytest.mark.slow
def test_round_trip_1000_varied_captions(llmzip):
    texts = SPECIAL + _captions(1000 - len(SPECIAL))
    assert len(texts) >= 1000
    streams = llmzip.encode_many(texts)
    assert llmzip.decode_many(streams) == texts


def test_the_integer_models_products_are_exact_on_both_engines_and_its_rows_independent_of_the_batch(llmzip):
    """The two matrix-product engines (the int32 kernel below BLAS_MIN_ROWS rows, float32 BLAS over exact integer
    chunks from it) give the int64 product at the int8 extremes, K past one BLAS chunk; the model's logits for a
    row are the same computed alone, beside 29 other rows (BLAS) or in a prefill with its predecessors."""
    from ssrloc.compression.intlm import BLAS_CHUNK, BLAS_MIN_ROWS, QLinear, _exact_matmul, _isqrt

    rng = np.random.default_rng(1)
    k = BLAS_CHUNK + 512
    w = rng.integers(-127, 128, (37, k)).astype(np.int8)
    w[:3] = 127
    lin = QLinear(w, np.ones(37, np.int64), np.zeros(37, np.int64))
    for rows in (1, 2, 3, BLAS_MIN_ROWS - 1, BLAS_MIN_ROWS, 70):  # serial, parallel int32; BLAS
        q = rng.integers(-127, 128, (rows, k)).astype(np.int8)
        q[0] = 127
        q[-1] = -127
        ref = q.astype(np.int64) @ w.astype(np.int64).T
        assert np.array_equal(np.asarray(_exact_matmul(q, lin)).astype(np.int64), ref), rows
        assert abs(ref).max() >= 127 * 127 * k - 1  # the extreme rows reach the bound
    for n in (0, 1, 3, 4, 2**52 - 1, 2**52, 2**61 + 12345, 2**62 - 1):
        r = _isqrt(n)
        assert r * r <= n < (r + 1) * (r + 1), n
    model = llmzip.model
    ids = np.array(llmzip.tokens("A red office chair next to the window.")[:-1])
    m = len(ids)
    c1 = model.new_cache(1)
    alone = model.logits(model.forward(ids, np.zeros(m, np.int64), np.arange(m), c1))  # a prefill, int32 kernel
    c30 = model.new_cache(30)
    steps = []
    for p in range(m):  # 30 sequences in lockstep, the same one in row 17: BLAS at every step
        h = model.forward(np.full(30, ids[p]), np.arange(30), np.full(30, p), c30)
        steps.append(model.logits(h[17:18])[0])
    assert np.array_equal(alone, np.array(steps))
    freq = model.frequencies(alone[:3], 24)
    assert (freq >= 1).all() and (freq.sum(axis=1) == 1 << 24).all()


def test_portable_streams_decode_bit_exactly_under_other_kernels_threads_and_batches(llmzip, tmp_path):
    """The portable coder's streams, coded here, decode to the same texts and re-encode to the same bytes in fresh
    processes under torch's default kernels and AVX2 (ATEN_CPU_CAPABILITY), at 1 and 2 threads (numba, BLAS,
    torch), batched and one caption at a time (`decode_at`: its own one-row steps on the int32 kernel, where
    the batch runs BLAS) — and on another ISA's code altogether: numba compiled for a generic x86-64 CPU (no AVX)
    and OpenBLAS's kernels for another core type (OPENBLAS_CORETYPE; its own blocking and summation order)."""
    import os

    texts = _captions(24, seed=3) + SPECIAL[1:3]  # 26 streams: the batched decode's first steps run BLAS
    streams = llmzip.encode_many(texts)
    assert streams[:5] == [llmzip.encode(t) for t in texts[:5]]  # one at a time: the same bytes
    (tmp_path / "s.json").write_text(json.dumps({"texts": texts, "streams": [s.hex() for s in streams]}))
    code = ("import json, sys\n"
            "from ssrloc.compression import load_text_codec\n"
            f"d = json.load(open({str(tmp_path / 's.json')!r}))\n"
            "streams = [bytes.fromhex(h) for h in d['streams']]\n"
            "z = load_text_codec('llmzip')\n"
            "batched = z.decode_many(streams)\n"
            "alone = [z.decode_at(streams, i) for i in (0, 7, len(streams) - 1)]\n"
            "again = [s.hex() for s in z.encode_many(d['texts'])]\n"
            "import torch, threadpoolctl\n"
            "blas = [i.get('architecture') for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas']\n"
            "print(json.dumps({'identity': z.identity, 'batched': batched, 'alone': alone, 'again': again,\n"
            "                  'kernels': torch.backends.cpu.get_cpu_capability(), 'blas': blas}))\n")
    seen, blas = set(), set()
    generic = {"NUMBA_CPU_NAME": "generic", "OPENBLAS_CORETYPE": "Prescott"}
    for cap, threads, isa in (("default", 1, generic), ("default", 2, {}), ("avx2", 1, {}), ("avx2", 2, {})):
        env = dict(os.environ, ATEN_CPU_CAPABILITY=cap, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
                   OPENBLAS_NUM_THREADS=str(threads), **isa)
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
        assert r.returncode == 0, r.stderr[-2000:]
        res = json.loads(r.stdout.strip().splitlines()[-1])
        seen.add(res["kernels"])
        blas.update(res["blas"])
        assert res["identity"] == llmzip.identity
        assert res["batched"] == texts, (cap, threads)
        assert res["alone"] == [texts[0], texts[7], texts[-1]], (cap, threads)
        assert res["again"] == [s.hex() for s in streams], (cap, threads)
    assert "DEFAULT" in seen  # the other kernel family really ran
    assert len(blas) >= 2, blas  # and another BLAS core type's kernels


def test_the_fast_tokenizer_gives_transformers_ids_and_text(float_llmzip, llmzip):
    """The portable coder tokenizes through `tokenizers` alone (no transformers import): the same ids and the
    same decoded text as the float coder's transformers tokenizer, and the same vocabulary hash."""
    from ssrloc.compression.lm import _tokenizer_hash

    ht, ft = float_llmzip.lm.tokenizer, llmzip.model.tokenizer
    for t in SPECIAL + _captions(10, seed=2) + ["<|im_end|> special", " \u00a0nbsp"]:
        ids = ht.encode(t, add_special_tokens=False)
        assert ft.encode(t, add_special_tokens=False) == ids
        assert ft.decode(ids, clean_up_tokenization_spaces=False) == ht.decode(ids, clean_up_tokenization_spaces=False)
    assert _tokenizer_hash(ft) == _tokenizer_hash(ht) and ft.eos_token_id == ht.eos_token_id


def test_portable_bytes_within_5_percent_of_the_float_coders(float_llmzip, llmzip):
    """The integer model's code lengths against the float model's on 48 scene captions (the issue's bound: 5 %;
    measured on the 176 map captions of rooms 0/1: benchmarks/bench_llmzip.py)."""
    texts = _captions(48, seed=6)
    portable = np.mean([len(s) for s in llmzip.encode_many(texts)])
    floating = np.mean([len(s) for s in float_llmzip.encode_many(texts)])
    assert portable <= 1.05 * floating, (portable, floating)
    assert llmzip.ideal_bits(texts).mean() <= 1.05 * float_llmzip.ideal_bits(texts).mean()


def test_a_tampered_integer_model_cache_is_rebuilt_not_used(llmzip, tmp_path, monkeypatch):
    """The integer model cached per machine: loaded back it has the same identity; one flipped weight in the cache
    and its identity no longer matches the manifest, so the cache is not used."""
    from ssrloc.compression.intlm import _load_folder, _write_folder

    folder = tmp_path / "int"
    _write_folder(folder, llmzip.model)
    back = _load_folder(folder, llmzip.model.name)
    assert back is not None and back.identity == llmzip.model.identity
    with np.load(folder / "arrays.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["l3.down.w"] = arrays["l3.down.w"].copy()
    arrays["l3.down.w"][5, 7] ^= 1
    np.savez(folder / "arrays.npz", **arrays)
    assert _load_folder(folder, llmzip.model.name) is None


def test_batched_coder_round_trips_and_a_decoder_batching_otherwise_is_never_wrong(float_llmzip):
    """All lockstep blocks of >= 8 captions advance in one forward: 16 + 9 captions (the last block runs in the
    batch) and 16 + 3 (a last block of < 8 runs alone, so it codes exactly what the first, block-at-a-time coder
    coded). Every stream decodes, one caption decodes with only its batch (decode_at), and a decoder that batches
    differently from the encoder (the 9-caption block alone) gets the right texts or a CodecError, never a wrong
    text. The first six words of each caption (at most 10 tokens; their first sentences 13): what is tested is how blocks
    batch, and a block runs to its longest text (whole captions: test_round_trip_*)."""
    from reference_llmzip import encode_blockwise

    assert float_llmzip._groups(25) == [[(0, 16), (16, 25)]]  # one forward for both blocks
    for n in (25, 19):
        texts = [" ".join(t.split()[:6]) for t in _captions(n, seed=21 + n)]
        streams = float_llmzip.encode_many(texts)
        assert float_llmzip.decode_many(streams) == texts
        if n == 19:
            assert float_llmzip.decode_at(streams, n - 1) == texts[-1] and float_llmzip.decode_at(streams, 0) == texts[0]
            assert streams[16:] == encode_blockwise(float_llmzip, texts[16:])
        else:
            try:
                assert float_llmzip.decode_many(streams[16:]) == texts[16:]
            except CodecError as e:
                assert "checksum" in str(e) or "corrupt" in str(e)


def test_batches_are_at_most_batch_blocks_blocks_and_a_small_last_block_runs_alone(float_llmzip):
    b = [(s, s + 16) for s in range(0, 160, 16)]
    assert float_llmzip._groups(163) == [b[0:4], b[4:8], b[8:10], [(160, 163)]]
    assert float_llmzip._groups(169) == [b[0:4], b[4:8], b[8:10] + [(160, 169)]]
    assert float_llmzip._groups(5) == [[(0, 5)]]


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
def test_decode_in_fresh_process_with_other_thread_count(float_llmzip, tmp_path):
    import torch

    texts = _captions(20, seed=3) + SPECIAL[:5]
    streams = float_llmzip.encode_many(texts)
    (tmp_path / "s.json").write_text(json.dumps([s.hex() for s in streams]))
    other = 1 if torch.get_num_threads() != 1 else 2
    code = (
        "import json, sys, torch\n"
        f"torch.set_num_threads({other})\n"
        "from ssrloc.compression import load_text_codec\n"
        "from ssrloc import CodecError\n"
        f"streams = [bytes.fromhex(h) for h in json.load(open({str(tmp_path / 's.json')!r}))]\n"
        "try:\n    out = load_text_codec('llmzip-float').decode_many(streams)\n    print(json.dumps({'ok': out}))\n"
        "except CodecError as e:\n    print(json.dumps({'codec_error': str(e)}))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res.get("ok") == texts or "codec_error" in res
    assert "ok" in res  # coding pins its own thread count, so the ambient count does not matter


def test_the_lm_cache_gives_the_gguf_models_streams_and_refuses_tampered_weights(float_llmzip, tmp_path):
    """The de-quantized SmolLM2 cached once per machine: loaded back it codes the same bytes as the model
    de-quantized from the GGUF file; a cache whose weights do not hash to its manifest is not used."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from ssrloc.compression.llmzip import LLMZip
    from ssrloc.compression.lm import CausalLM, _load_cached, _write_cache

    lm = float_llmzip.lm
    folder = tmp_path / "lm"
    _write_cache(folder, lm.tokenizer, lm.model)
    tok, model = _load_cached(folder, torch, AutoTokenizer, AutoModelForCausalLM)
    texts = [t.split("\n")[0] for t in _captions(6, seed=11)]  # any texts: the same bytes is what is tested
    cached = LLMZip(CausalLM(lm.name, model.eval(), tok, lm.fingerprint), float_llmzip.cfg)
    assert cached.encode_many(texts) == float_llmzip.encode_many(texts)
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
def test_decoder_with_other_coding_threads_is_exact_or_codec_error(float_llmzip):
    texts = _captions(8, seed=4)
    streams = float_llmzip.encode_many(texts)
    other = load_text_codec("llmzip-float", threads=1 if float_llmzip.cfg.threads != 1 else 2)
    assert other.identity != float_llmzip.identity  # a container refuses it before decoding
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


def test_an_option_a_coder_does_not_take_is_a_usage_error_naming_it():
    from ssrloc import UsageError

    with pytest.raises(UsageError, match="no option block.*streams"):
        load_text_codec("llmzip", block=64)  # the float coder's option, not the portable one's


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


def test_a_float_container_is_refused_under_other_kernels_naming_both_and_recode_makes_it_portable(float_llmzip, llmzip,
                                                                                                   tmp_path, rng):
    """A float coder's captions decode only under the float kernels that coded them: under torch's default kernels
    (what torch runs on a CPU without AVX2) the container is refused before any token, naming the coder and both
    kernel families, never called corrupt. `ssrloc recode` (here, under the coder's kernels) writes a portable
    container with the same decoded captions and records, which that other process then reads."""
    import os

    import torch

    from helpers import synthetic_map
    from ssrloc.compression import decode_captions, read_container
    from ssrloc.experiments.compress import compress_map, recode_container

    here = torch.backends.cpu.get_cpu_capability()
    if here == "DEFAULT":
        pytest.skip("this CPU runs torch's default kernels already: no other family to decode under")
    omap = synthetic_map(rng, 12, 0, captions=True)
    compress_map(object_map=omap, method="pca-image+llmzip", dims=[4], out=tmp_path / "c.ssrz", text_codec="llmzip-float")
    float_c = read_container(tmp_path / "c.ssrz")
    assert float_c.header["text_codec_kernels"] == float_llmzip.kernels
    assert float_c.header["text_codec"] == float_llmzip.identity
    default = dict(os.environ, ATEN_CPU_CAPABILITY="default")

    def cli(*args, env=None):
        return subprocess.run([sys.executable, "-m", "ssrloc.cli", *args, "--quiet"], capture_output=True, text=True,
                              timeout=300, env=env)
    r = cli("inspect", str(tmp_path / "c.ssrz"), env=default)
    assert r.returncode == 1, r.stderr
    err = r.stderr.strip()
    assert f"under {float_llmzip.kernels}" in err and "DEFAULT" in err and float_llmzip.identity in err, err
    assert "corrupt (" not in err and "recode" in err, err
    assert cli("recode", str(tmp_path / "c.ssrz"), "--out", str(tmp_path / "p.ssrz"), env=default).returncode == 1
    ok = cli("recode", str(tmp_path / "c.ssrz"), "--out", str(tmp_path / "p.ssrz"))
    assert ok.returncode == 0 and "re-coded" in ok.stdout, ok.stderr
    portable = read_container(tmp_path / "p.ssrz")
    assert portable.header["text_codec"] == llmzip.identity and "text_codec_kernels" not in portable.header
    assert [r.vector for r in portable.records] == [r.vector for r in float_c.records]
    assert decode_captions(portable, llmzip) == decode_captions(float_c, float_llmzip) == list(omap.captions)
    there = cli("inspect", str(tmp_path / "p.ssrz"), env=default)
    assert there.returncode == 0 and "captions decoded and checked" in there.stdout and "portable" in there.stdout, \
        there.stderr
    again = recode_container(tmp_path / "p.ssrz", tmp_path / "q.ssrz")
    assert again.already_portable and again.captions == 0
    assert (tmp_path / "q.ssrz").read_bytes() == (tmp_path / "p.ssrz").read_bytes()


def test_a_portable_stream_failing_its_check_is_corrupt_and_another_coder_is_refused_naming_both(llmzip, tmp_path, rng):
    """Under the portable coder's own identity a stream that fails a check says corrupt, naming the record; a
    container of another portable identity (another context) is refused before decoding, naming both."""
    from dataclasses import replace

    from helpers import synthetic_map
    from ssrloc import ContainerError
    from ssrloc.compression import decode_captions, from_bytes, read_container, to_bytes
    from ssrloc.experiments.compress import compress_map

    omap = synthetic_map(rng, 6, 0, captions=True)
    compress_map(object_map=omap, method="pca-image+llmzip", dims=[4], out=tmp_path / "c.ssrz")
    c = read_container(tmp_path / "c.ssrz")
    bad = list(c.records)
    cap = bytearray(bad[2].caption)
    cap[1] ^= 0xFF
    bad[2] = replace(bad[2], caption=bytes(cap))
    forged = from_bytes(to_bytes(c.header, c.params, bad))
    with pytest.raises(ContainerError, match="stream 2 is corrupt|stream 2 failed|stream 2 is not"):
        decode_captions(forged, llmzip, "c.ssrz")
    other = load_text_codec("llmzip", context="Another instruction.\n")
    with pytest.raises(ContainerError, match=f"{c.header['text_codec']}.*portable.*{other.identity}"):
        decode_captions(c, other, "c.ssrz")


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
