"""Runs the CLI on malformed datasets, forged containers, odd arguments and output collisions, and counts
the outcomes: a named one-line error, a traceback / internal error, a silent success where an error was due,
a hang, and any input the command changed.

    python tools/fuzz_cli.py [--work DIR] [--only SUBSTRING] [--json OUT]

Each case runs `ssrloc.cli.main(argv)` in this process (one LM load for all of them) under a 120 s alarm.
`cases()` is also what `tests/test_fuzz.py` samples from.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import shutil
import signal
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from ssrloc.cli import main as cli_main  # noqa: E402
from ssrloc.compression import from_bytes, to_bytes  # noqa: E402

HANG_S = 120
# files a map traversal may lack: mapping uses the poses, not the odometry (real Replica ships no odometry.txt)
OPTIONAL_FOR_MAPPING = {"map-odometry-missing"}
# allowed with a warning: a query traversal without odometry.txt (real Replica) gets odometry synthesized
WARNED = {"localize": {"query-odometry-missing": "odometry was synthesized"}}


@dataclass
class Case:
    name: str
    argv: list[str]
    expect: str = "error"  # "error": must fail with a named error; "ok": must succeed
    prepare: Callable[[], None] | None = None
    inputs: list[Path] = field(default_factory=list)  # must be byte-identical afterwards
    check_ok: Callable[[str], str | None] | None = None  # for "ok": output -> why the result is wrong, or None
    names: str | None = None  # for "error": what the one-line error must name (a path, a pid); else "misnamed"


@dataclass
class Outcome:
    name: str
    kind: str  # named | misnamed | traceback | silent | hang | false-alarm | input-changed | ok
    rc: int
    seconds: float
    message: str


# ------------------------------------------------------------------ fixtures
def build_fixtures(work: Path, with_ssr: bool = True) -> dict[str, Path]:
    """A small room and street, their maps, a pca-image and (with_ssr, which loads the LM) an ssr container."""
    work.mkdir(parents=True, exist_ok=True)
    f = {"ds": work / "ds", "kds": work / "kds", "map": work / "map", "pca": work / "pca.ssrz", "ssr": work / "ssr.ssrz",
         "codec": work / "codec.ssrc", "shared": work / "shared.ssrz", "ds2": work / "ds2", "pca2": work / "pca2.ssrz"}
    quiet = ["--quiet"]
    if not f["ds"].exists():
        _must(["scene", "--kind", "replica", "--objects", "20", "--frames", "16", "--out", str(f["ds"])] + quiet)
    if not f["kds"].exists():
        _must(["scene", "--kind", "kitti", "--length-m", "40", "--frames", "10", "--out", str(f["kds"])] + quiet)
    if not f["map"].exists():
        _must(["map", str(f["ds"]), "--out", str(f["map"])] + quiet)
    if not f["pca"].exists():
        _must(["compress", str(f["map"]), "--method", "pca-image", "--dims", "8", "--out", str(f["pca"])] + quiet)
    if not f["pca2"].exists():  # another room: the wrong map of `ds`
        if not f["ds2"].exists():
            _must(["scene", "--kind", "replica", "--seed", "7", "--objects", "20", "--frames", "16", "--out",
                   str(f["ds2"])] + quiet)
        _must(["map", str(f["ds2"]), "--out", str(work / "map2")] + quiet)
        _must(["compress", str(work / "map2"), "--method", "pca-image", "--dims", "8", "--out", str(f["pca2"])] + quiet)
    if not f["codec"].exists():
        _must(["train-codec", "--maps", str(f["map"]), "--method", "pca-image", "--dims", "4,8", "--out", str(f["codec"])] + quiet)
    if not f["shared"].exists():
        _must(["compress", str(f["map"]), "--codec", str(f["codec"]), "--out", str(f["shared"])] + quiet)
    if not with_ssr:
        del f["ssr"]
    elif not f["ssr"].exists():
        _must(["compress", str(f["map"]), "--method", "ssr", "--dims", "8", "--out", str(f["ssr"])] + quiet)
    return f


def _must(argv: list[str]) -> None:
    rc, err = _call(argv)
    if rc != 0:
        raise SystemExit(f"fixture failed: ssrloc {' '.join(argv)}: {err}")


def _call(argv: list[str]) -> tuple[int, str]:
    """(exit code, stderr + stdout)."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = cli_main(argv)
        except SystemExit as e:  # argparse
            rc = e.code if isinstance(e.code, int) else 2
    return rc, err.getvalue() + out.getvalue()


def _digest(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        files = sorted(p.rglob("*")) if p.is_dir() else [p]
        for q in files:
            if q.is_file():
                h.update(str(q).encode()); h.update(q.read_bytes())
    return h.hexdigest()


def run_case(case: Case) -> Outcome:
    if case.prepare:
        case.prepare()
    before = _digest(case.inputs)

    def alarm(signum, frame):
        raise TimeoutError

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(HANG_S)
    t = time.perf_counter()
    try:
        rc, err = _call(case.argv)
    except TimeoutError:
        return Outcome(case.name, "hang", -1, time.perf_counter() - t, f"> {HANG_S} s")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    dt = time.perf_counter() - t
    lines = [x for x in err.strip().splitlines() if x.strip() and "error" in x]
    msg = lines[-1] if lines else err.strip()[-200:]
    if _digest(case.inputs) != before:
        kind = "input-changed"
    elif "Traceback" in err or "internal error" in err:
        kind = "traceback"
    elif rc == 0:
        bad = case.check_ok(err) if (case.expect == "ok" and case.check_ok) else None
        kind = "silent" if case.expect == "error" or bad else "ok"
        msg = bad or msg
    else:
        kind = "named" if case.expect == "error" else "false-alarm"
        if kind == "named" and case.names and case.names not in err:
            kind, msg = "misnamed", f"does not name {case.names}: {msg}"
    return Outcome(case.name, kind, rc, dt, msg[:300])


# ------------------------------------------------------------------ case builders
def _copy(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
    shutil.copytree(src, dst) if src.is_dir() else shutil.copy(src, dst)
    return dst


def _edit_json(path: Path, fn) -> None:
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def _set(d: dict, keys: str, value) -> None:
    *head, last = keys.split(".")
    for k in head:
        d = d[k]
    if value is KeyError:
        del d[last]
    else:
        d[last] = value


def _forge(src: Path, dst: Path, header_fn=None, records_fn=None, params_fn=None) -> None:
    c = from_bytes(src.read_bytes(), str(src))
    header, params, records = dict(c.header), dict(c.params), list(c.records)
    if header_fn:
        header_fn(header)
    if params_fn:
        params_fn(params)
    if records_fn:
        records = records_fn(records)
    dst.write_bytes(to_bytes(header, params, records))


def _raw_header(src: Path, dst: Path, header_bytes: bytes) -> None:
    """Replace the header JSON by arbitrary bytes, with every checksum made valid again."""
    import struct

    data = src.read_bytes()
    hlen = struct.unpack("<I", data[6:10])[0]
    body = data[:6] + struct.pack("<I", len(header_bytes)) + header_bytes + struct.pack("<I", zlib.crc32(header_bytes))
    rest = data[10 + hlen + 4:-4]
    out = body + rest
    dst.write_bytes(out + struct.pack("<I", zlib.crc32(out)))


def cases(f: dict[str, Path], work: Path, seed: int = 0) -> list[Case]:
    rng = np.random.default_rng(seed)
    ds, kds, omap, pca, ssr = f["ds"], f["kds"], f["map"], f["pca"], f.get("ssr")
    c: list[Case] = []
    out = work / "out"

    def fresh_out():
        for p in [out, *out.parent.glob(out.name + ".*")]:  # --traj-out writes OUT.est.tum, OUT.gt.kitti, ...
            if p.exists():
                shutil.rmtree(p) if p.is_dir() else p.unlink()

    # ---- malformed replica datasets: map (mapping) and localize (query) both read them
    def ds_case(name, mutate, cmds=("map", "localize")):
        bad = work / f"bad-{name}"

        def prep():
            _copy(ds, bad)
            mutate(bad)
            fresh_out()

        for cmd in cmds:
            argv = (["map", str(bad), "--out", str(out), "--quiet"] if cmd == "map" else
                    ["localize", str(bad), "--map", str(pca), "--traj-out", str(out), "--quiet", "--particles", "300"])
            tv = "map" if cmd == "map" else "query"
            if tv in name or "scene" in name or "both" in name:
                if name in WARNED.get(cmd, {}):  # allowed, but the output must say what was done
                    said = WARNED[cmd][name]
                    c.append(Case(f"dataset/{name}/{cmd}", argv, "ok", prep, [pca],
                                  lambda text, said=said: None if said in text else f"no warning saying '{said}'"))
                else:
                    ok = name in OPTIONAL_FOR_MAPPING and cmd == "map"
                    c.append(Case(f"dataset/{name}/{cmd}", argv, "ok" if ok else "error", prep, [pca]))

    def txt(rel, content):
        def m(root):
            p = root / rel
            p.write_bytes(content) if isinstance(content, bytes) else p.write_text(content)
        return m

    for tv in ("map", "query"):
        good_row = (ds / tv / "traj.txt").read_text().splitlines()[0]
        n = len((ds / tv / "traj.txt").read_text().splitlines())
        ds_case(f"{tv}-traj-binary", txt(f"{tv}/traj.txt", bytes(rng.integers(0, 256, 400, dtype=np.uint8))))
        ds_case(f"{tv}-traj-not-utf8", txt(f"{tv}/traj.txt", b"\xff\xfe" + good_row.encode() * 3))
        ds_case(f"{tv}-traj-15-numbers", txt(f"{tv}/traj.txt", "\n".join([" ".join(good_row.split()[:15])] * n)))
        ds_case(f"{tv}-traj-nan", txt(f"{tv}/traj.txt", "\n".join([good_row.replace(good_row.split()[3], "nan", 1)] * n)))
        ds_case(f"{tv}-traj-non-rigid", txt(f"{tv}/traj.txt", "\n".join(["2 0 0 0 0 2 0 0 0 0 2 0 0 0 0 1"] * n)))
        ds_case(f"{tv}-traj-empty", txt(f"{tv}/traj.txt", ""))
        ds_case(f"{tv}-traj-short", txt(f"{tv}/traj.txt", good_row + "\n"))
        ds_case(f"{tv}-traj-missing", lambda r, tv=tv: (r / tv / "traj.txt").unlink())
        ds_case(f"{tv}-odometry-garbage", txt(f"{tv}/odometry.txt", "a b c\n"))
        ds_case(f"{tv}-odometry-missing", lambda r, tv=tv: (r / tv / "odometry.txt").unlink())
        ds_case(f"{tv}-gravity-garbage", txt(f"{tv}/gravity.txt", "1 2\n"))
        ds_case(f"{tv}-times-garbage", txt(f"{tv}/times.txt", "x\n"))
        for key, val in (("fx", 0), ("fx", -150.0), ("fy", float("nan")), ("scale", 0), ("w", 10), ("h", "a"),
                         ("cx", None), ("fx", KeyError)):
            ds_case(f"{tv}-cam-{key}-{val if val is not KeyError else 'missing'}",
                    lambda r, tv=tv, key=key, val=val: _edit_json(r / tv / "cam_params.json",
                                                                  lambda d: _set(d, f"camera.{key}", val)))
        ds_case(f"{tv}-cam-not-json", txt(f"{tv}/cam_params.json", "{camera"))
        ds_case(f"{tv}-cam-deep", txt(f"{tv}/cam_params.json", "[" * 200_000))
        ds_case(f"{tv}-depth-8bit", lambda r, tv=tv: _image(r / tv / "results" / "depth000000.png", "L8"))
        ds_case(f"{tv}-depth-wrong-size", lambda r, tv=tv: _image(r / tv / "results" / "depth000000.png", "small16"))
        ds_case(f"{tv}-depth-truncated", lambda r, tv=tv: _truncate(r / tv / "results" / "depth000001.png"))
        ds_case(f"{tv}-depth-missing", lambda r, tv=tv: (r / tv / "results" / "depth000002.png").unlink())
        ds_case(f"{tv}-depth-bomb", lambda r, tv=tv: _image(r / tv / "results" / "depth000000.png", "bomb"))
        ds_case(f"{tv}-rgb-wrong-size", lambda r, tv=tv: _image(r / tv / "results" / "frame000000.jpg", "smallrgb"))
        ds_case(f"{tv}-rgb-garbage", txt(f"{tv}/results/frame000001.jpg", b"not a jpeg"))
        ds_case(f"{tv}-rgb-missing", lambda r, tv=tv: (r / tv / "results" / "frame000003.jpg").unlink())
        ds_case(f"{tv}-instances-missing", lambda r, tv=tv: shutil.rmtree(r / tv / "instances"))
        ds_case(f"{tv}-folder-missing", lambda r, tv=tv: shutil.rmtree(r / tv))
    for key, val in (("kind", "mars"), ("objects", "x"), ("objects", KeyError), ("kind", KeyError), ("objects", [{"id": "a"}])):
        ds_case(f"scene-json-{key}-{'missing' if val is KeyError else str(val)[:10]}",
                lambda r, key=key, val=val: _edit_json(r / "scene.json", lambda d: _set(d, key, val)))
    ds_case("scene-json-not-json", txt("scene.json", "{"))
    ds_case("scene-json-deep", txt("scene.json", "[" * 200_000))
    ds_case("scene-json-binary", txt("scene.json", bytes(range(256))))
    ds_case("scene-json-list", txt("scene.json", "[1, 2]"))

    # ---- malformed KITTI datasets
    def k_case(name, mutate):
        bad = work / f"kbad-{name}"

        def prep():
            _copy(kds, bad)
            mutate(bad)
            fresh_out()

        c.append(Case(f"kitti/{name}/map", ["map", str(bad), "--out", str(out), "--quiet"], prepare=prep))

    calib = (kds / "sequences/00/calib.txt").read_text()
    p2 = next(line for line in calib.splitlines() if line.startswith("P2:"))
    k_case("p2-nan", lambda r: (r / "sequences/00/calib.txt").write_text(calib.replace(p2, "P2: " + " ".join(["nan"] * 12))))
    k_case("p2-singular", lambda r: (r / "sequences/00/calib.txt").write_text(calib.replace(p2, "P2: " + " ".join(["0"] * 12))))
    k_case("p2-missing", lambda r: (r / "sequences/00/calib.txt").write_text(calib.replace(p2, "")))
    k_case("p2-short", lambda r: (r / "sequences/00/calib.txt").write_text(calib.replace(p2, "P2: 1 2 3")))
    k_case("calib-missing", lambda r: (r / "sequences/00/calib.txt").unlink())
    k_case("poses-garbage", lambda r: (r / "poses/00.txt").write_text("1 2 3\n"))
    k_case("poses-binary", lambda r: (r / "poses/00.txt").write_bytes(bytes(range(256)) * 3))
    k_case("poses-missing", lambda r: (r / "poses/00.txt").unlink())
    k_case("depth-wrong-size", lambda r: _image(next(iter(sorted((r / "sequences/00/depth_2").iterdir()))), "small16"))
    k_case("depth-8bit", lambda r: _image(next(iter(sorted((r / "sequences/00/depth_2").iterdir()))), "L8"))
    k_case("image-missing", lambda r: next(iter(sorted((r / "sequences/00/image_2").iterdir()))).unlink())

    # ---- forged / damaged containers: inspect and localize both
    def ctr_case(name, make, src=pca, expect="error"):
        if src is None:  # no ssr fixture
            return
        bad = work / f"ctr-{name}.ssrz"

        def prep():
            make(src, bad)
            fresh_out()

        c.append(Case(f"container/{name}/inspect", ["inspect", str(bad), "--quiet"], expect, prep, [bad]))
        c.append(Case(f"container/{name}/localize", ["localize", str(ds), "--map", str(bad), "--traj-out", str(out), "--quiet",
                                                     "--particles", "300"], expect, prep, [bad]))

    data = pca.read_bytes()
    for n in sorted({0, 3, 4, 8, 12, len(data) // 3, len(data) // 2, len(data) - 5, len(data) - 1}):
        ctr_case(f"truncated-{n}", lambda s, d, n=n: d.write_bytes(s.read_bytes()[:n]))
    flips = np.concatenate([rng.choice(len(data), 6, replace=False), len(data) - 1 - rng.choice(300, 6, replace=False)])
    for i, pos in enumerate(flips):  # anywhere, and in the records / file checksum at the end
        def flip(s, d, pos=int(pos), bit=int(rng.integers(8))):
            b = bytearray(s.read_bytes()); b[pos] ^= 1 << bit; d.write_bytes(bytes(b))
        ctr_case(f"bitflip-{i}", flip)
    ctr_case("appended", lambda s, d: d.write_bytes(s.read_bytes() + b"\0"))
    ctr_case("empty-file", lambda s, d: d.write_bytes(b""))
    ctr_case("not-a-container", lambda s, d: d.write_bytes(b"PK\x03\x04" + bytes(100)))
    for key, val in (("bits", 0), ("bits", 3), ("bits", 64), ("bits", "x"), ("dims", []), ("dims", [0]),
                     ("dims", [100000]), ("dims", "x"), ("stored_dims", 0), ("stored_dims", 100000), ("feature_dim", 0),
                     ("feature_dim", -1), ("feature_dim", 10**9), ("method", "nope"), ("method", "jpeg"), ("method", 7),
                     ("objects", 0), ("objects", -1), ("objects", 10**9), ("bits", None)):
        ctr_case(f"header-{key}-{str(val)[:8]}", lambda s, d, key=key, val=val: _forge(s, d, lambda h: h.__setitem__(key, val)))
    for key in ("bits", "dims", "method", "objects", "feature_dim", "stored_dims"):
        ctr_case(f"header-missing-{key}", lambda s, d, key=key: _forge(s, d, lambda h: h.pop(key, None)))
    ctr_case("header-deep", lambda s, d: _raw_header(s, d, b"[" * 200_000))
    ctr_case("header-not-json", lambda s, d: _raw_header(s, d, b"{method"))
    ctr_case("header-list", lambda s, d: _raw_header(s, d, b"[1,2,3]"))
    ctr_case("header-binary", lambda s, d: _raw_header(s, d, bytes(range(256))))
    ctr_case("params-dropped", lambda s, d: _forge(s, d, params_fn=lambda p: p.clear()))
    ctr_case("params-wrong-shape", lambda s, d: _forge(s, d, params_fn=lambda p: [p.__setitem__(k, np.zeros((2, 2), v.dtype))
                                                                                for k, v in list(p.items())]))
    ctr_case("params-nan", lambda s, d: _forge(s, d, params_fn=lambda p: [p.__setitem__(k, np.full_like(v, np.nan))
                                                                         for k, v in list(p.items()) if v.dtype.kind == "f"]))
    ctr_case("zero-records", lambda s, d: _forge(s, d, lambda h: h.__setitem__("objects", 0), lambda r: []))
    ctr_case("duplicate-ids", _dup_ids)
    ctr_case("short-vector", lambda s, d: _forge(s, d, records_fn=lambda r: [_rec(x, vector=x.vector[:-1]) for x in r]))
    ctr_case("caption-garbage", lambda s, d: _forge(s, d, records_fn=lambda r: [
        _rec(x, caption=bytes(np.random.default_rng(1).integers(0, 256, max(2, len(x.caption)), dtype=np.uint8))) for x in r]),
        src=ssr)
    ctr_case("caption-truncated", lambda s, d: _forge(s, d, records_fn=lambda r: [_rec(x, caption=x.caption[:3]) for x in r]),
             src=ssr)
    ctr_case("caption-missing", lambda s, d: _forge(s, d, records_fn=lambda r: [_rec(x, caption=b"") for x in r]), src=ssr)
    ctr_case("ssr-weights-dropped", lambda s, d: _forge(s, d, params_fn=lambda p: p.clear()), src=ssr)
    ctr_case("valid-pca", lambda s, d: shutil.copy(s, d), expect="ok")
    ctr_case("valid-ssr", lambda s, d: shutil.copy(s, d), src=ssr, expect="ok")

    # ---- shared codecs
    codec, shared = f["codec"], f["shared"]
    sloc = ["localize", str(ds), "--map", str(shared), "--quiet", "--particles", "300"]
    c.append(Case("codec/localize-without-codec", sloc, inputs=[shared]))
    c.append(Case("codec/localize-with-codec", sloc + ["--codec", str(codec)], "ok", inputs=[shared, codec]))
    c.append(Case("codec/localize-codec-is-container", sloc + ["--codec", str(pca)], inputs=[shared, pca]))
    c.append(Case("codec/localize-codec-missing", sloc + ["--codec", str(work / "nope.ssrc")], inputs=[shared]))
    c.append(Case("codec/own-codec-container-with-codec", ["localize", str(ds), "--map", str(pca), "--codec", str(codec),
                                                           "--quiet"], inputs=[pca, codec]))
    c.append(Case("codec/inspect-without-codec", ["inspect", str(shared), "--quiet"], inputs=[shared]))
    c.append(Case("codec/inspect-with-codec", ["inspect", str(shared), "--codec", str(codec), "--quiet"], "ok",
                  inputs=[shared, codec]))
    raw_codec = codec.read_bytes()
    for i, n in enumerate(sorted({0, 4, 10, len(raw_codec) // 2, len(raw_codec) - 1})):
        bad = work / f"codec-trunc-{i}.ssrc"
        c.append(Case(f"codec/truncated-{n}", sloc + ["--codec", str(bad)],
                      prepare=lambda bad=bad, n=n: bad.write_bytes(raw_codec[:n]), inputs=[shared]))
    for i, pos in enumerate(rng.choice(len(raw_codec), 6, replace=False)):
        bad = work / f"codec-flip-{i}.ssrc"

        def flip(bad=bad, pos=int(pos), bit=int(rng.integers(8))):
            b = bytearray(raw_codec); b[pos] ^= 1 << bit; bad.write_bytes(bytes(b))
        c.append(Case(f"codec/bitflip-{i}", sloc + ["--codec", str(bad)], prepare=flip, inputs=[shared]))
    tc = ["train-codec", "--maps", str(omap), "--quiet", "--out", str(work / "t.ssrc")]
    for flags in (["--method", "full"], ["--method", "jpeg"], ["--dims", "0"], ["--dims", "4,8", "--method", "ae-image"],
                  ["--dims", "100000"], ["--bits", "3"]):
        c.append(Case("codec/train" + "".join(flags), tc + flags, prepare=lambda: (work / "t.ssrc").unlink(missing_ok=True),
                      inputs=[omap]))
    for flags in (["--federated", "0"], ["--federated", "2", "--method", "pca-image"], ["--federated", "5"],
                  ["--rank", "1"], ["--init-method", "tcp://127.0.0.1:1"], ["--tau", "-1"], ["--tau", "0"],
                  ["--text-weight", "1.5"], ["--kl", "sideways"], ["--epochs", "0"], ["--local-epochs", "0"],
                  ["--federated", "2", "--init-method", "tcp://127.0.0.1:1", "--rank", "0", "--world-size", "2"],
                  ["--val", str(omap)], ["--val", str(work / "nomap")]):
        c.append(Case("codec/train" + "".join(flags).replace("/", "_").replace(":", "_"), tc + flags,
                      prepare=lambda: (work / "t.ssrc").unlink(missing_ok=True), inputs=[omap]))
    c.append(Case("codec/train-maps-missing", ["train-codec", "--maps", str(work / "nomap"), "--out", str(work / "t.ssrc")]))
    vpr = ["vpr", str(ds), "--out", str(out), "--quiet"]
    for name, flags in (("features-sim", ["--features", "sim"]), ("qualities-bad", ["--qualities", "png:3"]),
                        ("qualities-empty", ["--qualities", "jpeg:"]), ("method-bad", ["--methods", "zip"]),
                        ("hyperprior-level-7", ["--methods", "full,hyperprior", "--qualities", "hyperprior:7"]),
                        ("stride-0", ["--stride", "0"]), ("features-bad", ["--features", "efficientnet-lite9"])):
        c.append(Case(f"vpr/{name}", vpr + flags, prepare=fresh_out, inputs=[ds]))
    c.append(Case("vpr/not-a-dataset", ["vpr", str(omap), "--out", str(out)], prepare=fresh_out, inputs=[omap]))
    c.append(Case("vpr/missing", ["vpr", str(work / "nothing"), "--out", str(out)], prepare=fresh_out))
    c.append(Case("vpr/out-is-input", ["vpr", str(ds), "--out", str(ds)], inputs=[ds]))
    c.append(Case("codec/train-out-is-input", ["train-codec", "--maps", str(omap), "--out", str(omap / "objects.json")],
                  inputs=[omap]))
    c.append(Case("codec/compress-codec-garbage", ["compress", str(omap), "--codec", str(pca), "--out", str(work / "o.ssrz")],
                  prepare=lambda: (work / "o.ssrz").unlink(missing_ok=True), inputs=[omap, pca]))
    for v in ("x", "5..1", "-1", "1..2000", "3,3"):
        c.append(Case(f"codec/corpus-seeds-{v}", ["corpus", "--kind", "replica", "--seeds", v, "--out", str(out)],
                      prepare=fresh_out))

    # ---- arguments
    def arg(name, argv, expect="error", inputs=(), prepare=None):
        c.append(Case(f"args/{name}", argv, expect, prepare or fresh_out, list(inputs)))

    loc = ["localize", str(ds), "--map", str(pca), "--traj-out", str(out), "--quiet"]
    for v in ("0", "-5", "1e7", "1e8", "10000000", "x", ""):
        arg(f"localize-particles-{v}", loc + ["--particles", v], inputs=[ds, pca])
    arg("localize-particles-300", loc + ["--particles", "300"], "ok", [ds, pca])
    for v in ("0", "-1", "9", "10000", "x"):
        arg(f"localize-dims-{v}", loc + ["--dims", v], inputs=[ds, pca])
    arg("localize-traversal-nope", loc + ["--traversal", "nope"], inputs=[ds, pca])
    arg("localize-mode-nope", loc + ["--mode", "nope"], inputs=[ds, pca])
    arg("localize-seed--1", loc + ["--seed", "-1"], inputs=[ds, pca])
    arg("localize-map-missing", ["localize", str(ds), "--map", str(work / "nope.ssrz")])
    arg("localize-map-is-dir", ["localize", str(ds), "--map", str(omap)], inputs=[omap])
    arg("localize-dataset-missing", ["localize", str(work / "nope"), "--map", str(pca)])
    arg("localize-rrd-is-input", loc + ["--rrd", str(pca)], inputs=[ds, pca])
    arg("localize-rrd-is-dataset-file", loc + ["--rrd", str(ds / "scene.json")], inputs=[ds, pca])
    arg("localize-traj-out-is-input", ["localize", str(ds), "--map", str(pca), "--traj-out", str(ds / "query" / "traj"),
                                       "--quiet", "--overwrite"], inputs=[ds, pca])
    arg("localize-traj-out-is-dataset-prefix", ["localize", str(ds), "--map", str(pca), "--traj-out", str(ds), "--quiet", "--overwrite",
                                                "--particles", "300"], "ok", [ds, pca])  # writes DS.est.tum beside it
    arg("localize-rrd-parent-is-file", loc + ["--rrd", str(pca) + "/x.rrd"], inputs=[ds, pca])
    cmp = ["compress", str(omap), "--quiet"]
    for v in ("0", "-1", "10000", "x", "4,0"):
        arg(f"compress-dims-{v}", cmp + ["--method", "pca-image", "--dims", v, "--out", str(work / "o.ssrz")], inputs=[omap])
    for v in ("0", "3", "64", "x"):
        arg(f"compress-bits-{v}", cmp + ["--bits", v, "--out", str(work / "o.ssrz")], inputs=[omap])
    arg("compress-method-nope", cmp + ["--method", "nope", "--out", str(work / "o.ssrz")], inputs=[omap])
    arg("compress-out-is-input-file", cmp + ["--out", str(omap / "objects.json")], inputs=[omap])
    arg("compress-out-is-input", cmp + ["--out", str(omap)], inputs=[omap])
    arg("compress-map-missing", ["compress", str(work / "nomap"), "--out", str(work / "o.ssrz")])
    arg("compress-map-is-dataset", ["compress", str(ds), "--out", str(work / "o.ssrz")], inputs=[ds])
    arg("compress-out-parent-missing", cmp + ["--method", "pca-image", "--dims", "8", "--out",
                                              str(work / "no" / "such" / "o.ssrz")], "ok", [omap],  # parents are made
        prepare=lambda: shutil.rmtree(work / "no", ignore_errors=True))
    arg("compress-out-exists", cmp + ["--method", "pca-image", "--dims", "8", "--out", str(pca)], inputs=[omap, pca])
    arg("compress-out-exists-is-dir", cmp + ["--method", "pca-image", "--dims", "8", "--out", str(ds)], inputs=[omap, ds])
    arg("map-out-is-dataset", ["map", str(ds), "--out", str(ds), "--quiet"], inputs=[ds])
    arg("map-out-inside-dataset", ["map", str(ds), "--out", str(ds / "map"), "--quiet"], inputs=[ds])
    arg("map-out-exists", ["map", str(ds), "--out", str(omap), "--quiet"], inputs=[ds, omap])
    arg("map-dataset-missing", ["map", str(work / "nope"), "--out", str(out)])
    arg("map-dataset-is-file", ["map", str(pca), "--out", str(out)], inputs=[pca])
    arg("map-features-nope", ["map", str(ds), "--out", str(out), "--features", "nope"], inputs=[ds])
    arg("map-captions-nope", ["map", str(ds), "--out", str(out), "--captions", "hf:/no/such/model"], inputs=[ds])
    arg("map-traversal-nope", ["map", str(ds), "--out", str(out), "--traversal", "nope"], inputs=[ds])
    arg("map-seed--1", ["map", str(ds), "--out", str(out), "--seed", "-1"], inputs=[ds])
    sc = ["scene", "--quiet", "--kind", "replica", "--out", str(out)]  # a later --kind in the flags wins
    for flags in (["--kind", "mars"], ["--objects", "0"], ["--objects", "100000"], ["--frames", "1"], ["--frames", "x"],
                  ["--length-m", "-1"], ["--length-m", "0"], ["--length-m", "nan"], ["--seed", "-1"], ["--seed", "x"],
                  ["--rooms", "0"], ["--rooms", "1000"], ["--start", "-1"], ["--start", "100000", "--kind", "kitti"],
                  ["--ideal", "nope"], ["--path", str(work / "no-such-path.txt")], ["--path", str(pca)]):
        arg("scene" + "".join(flags).replace("/", "_")[:60], sc + flags)
    arg("scene-out-exists", ["scene", "--quiet", "--kind", "replica", "--out", str(ds)], inputs=[ds])
    arg("scene-out-is-file", ["scene", "--quiet", "--kind", "replica", "--out", str(pca)], inputs=[pca])
    arg("scene-out-parent-missing", ["scene", "--quiet", "--kind", "replica", "--objects", "20", "--frames", "8", "--out",
                                     str(work / "a" / "b" / "c")], expect="ok",
        prepare=lambda: shutil.rmtree(work / "a", ignore_errors=True))
    ev = ["eval", str(ds), "--out", str(out), "--quiet", "--methods", "pca-image", "--dims", "4", "--seeds", "1"]
    for flags in (["--particles", "0"], ["--particles", "1e7"], ["--scenes", "0"], ["--workers", "0"], ["--dims", "0"],
                  ["--methods", "nope"], ["--mode", "nope"], ["--seeds", "0"], ["--kind", "mars"], ["--bits", "5"],
                  ["--ray", "nosuchhost:1"]):
        arg("eval" + "".join(flags)[:50], ev + flags, inputs=[ds])
    arg("eval-out-is-input", ["eval", str(ds), "--out", str(ds), "--quiet"], inputs=[ds])
    arg("eval-dataset-and-kind", ev + ["--kind", "kitti"], inputs=[ds])
    arg("inspect-missing", ["inspect", str(work / "nope.ssrz")])
    arg("inspect-dir", ["inspect", str(ds)], inputs=[ds])
    arg("demo-out-is-file", ["demo", "--quick", "--out", str(pca), "--quiet"], inputs=[pca])
    arg("unknown-command", ["frobnicate"])
    arg("no-command", [])
    lies(c, f, work, fresh_out, ctr_case, ds_case, k_case, arg, out)
    leftovers(c, f, work, fresh_out, out)
    return c


def _holder() -> int:
    """A live process that is not this one (the other writer of a contested output): a sleeping child."""
    import subprocess

    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    _HOLDERS.append(p)
    return p.pid


_HOLDERS: list = []  # the children _holder started (ended at exit)


def _end_holders() -> None:
    for p in _HOLDERS:
        p.kill()
        p.wait()
    _HOLDERS.clear()


import atexit  # noqa: E402

atexit.register(_end_holders)


def leftovers(c: list[Case], f: dict[str, Path], work: Path, fresh_out, out: Path) -> None:
    """The classes of the reliability issue: two writers of one output, a map of another scene, a missing member of
    a map folder, a folder where a file is expected."""
    ds, omap, pca = f["ds"], f["map"], f["pca"]

    # two writers: another live ssrloc process holds the output's lock -> this run stops at once, naming it
    def held(target: Path):
        def prep():
            fresh_out()
            shutil.rmtree(target, ignore_errors=True) if target.is_dir() else target.unlink(missing_ok=True)
            target.parent.mkdir(parents=True, exist_ok=True)
            (target.parent / f".{target.name}.lock").write_text(f"{_holder()}\n")
        return prep

    def said(needle):
        return lambda text: None if needle in text else f"no '{needle}' in the output"

    rep = work / "race-report"
    for name, argv, target in (
            ("eval", ["eval", str(ds), "--methods", "pca-image", "--dims", "4", "--seeds", "1", "--particles", "100",
                      "--mode", "tracking", "--out", str(rep), "--quiet"], rep),
            ("compress", ["compress", str(omap), "--method", "pca-image", "--dims", "4", "--out", str(out), "--quiet"], out),
            ("map", ["map", str(ds), "--out", str(out), "--quiet"], out),
            ("localize-rrd", ["localize", str(ds), "--map", str(pca), "--particles", "100", "--rrd", str(out), "--quiet"],
             out),
            ("scene", ["scene", "--kind", "replica", "--objects", "12", "--frames", "6", "--out", str(out), "--quiet"],
             out)):
        c.append(Case(f"race/{name}-output-held-by-another-writer", argv, "error", held(target), [ds, omap, pca],
                      names="being written by another ssrloc process"))
    # a map of another scene: tracking runs on odometry and reads well; the note must say so (and the right map: none)
    wrong = ["localize", str(ds), "--map", str(f["pca2"]), "--particles", "300", "--mode", "tracking", "--json"]
    c.append(Case("wrongmap/localize-tracking-another-rooms-map", wrong, "ok", fresh_out, [ds, f["pca2"]],
                  said("does not explain the observations")))
    c.append(Case("wrongmap/localize-global-another-rooms-map", wrong[:-2] + ["global", "--json"], "ok", fresh_out,
                  [ds, f["pca2"]], said("does not explain the observations")))
    right = ["localize", str(ds), "--map", str(pca), "--particles", "300", "--mode", "tracking", "--json"]
    c.append(Case("wrongmap/localize-tracking-right-map-no-warning", right, "ok", fresh_out, [ds, pca],
                  lambda text: "a false warning" if "does not explain" in text else None))
    # a missing member of a map folder, named by its path; a folder where a file is expected, said so
    gone = work / "map-crop-gone"

    def prep_gone():
        _copy(omap, gone)
        first = sorted((gone / "crops").iterdir())[0]
        first.unlink()
        fresh_out()

    first_crop = sorted((omap / "crops").iterdir())[0].name if (omap / "crops").is_dir() else "?"
    for method in ("jpeg", "pca-image"):
        c.append(Case(f"missing/map-crop-deleted-compress-{method}", ["compress", str(gone), "--method", method,
                                                                      "--out", str(out), "--quiet"], "error", prep_gone,
                      names=str(gone / "crops" / first_crop)))
    c.append(Case("missing/map-features-deleted", ["compress", str(work / "map-feat-gone"), "--method", "pca-image",
                                                   "--out", str(out)], "error",
                  lambda: (_copy(omap, work / "map-feat-gone"), (work / "map-feat-gone" / "features.safetensors").unlink(),
                           fresh_out()), names="features.safetensors"))
    c.append(Case("missing/localize-map-folder-for-container", ["localize", str(ds), "--map", str(omap)], "error",
                  fresh_out, [ds, omap], names="is a folder"))


def _forge_codec(src: Path, dst: Path, header_fn=None, params_fn=None) -> None:
    """A `.ssrc` codec with its header / parameters changed and every checksum made valid again."""
    from ssrloc.compression.codecfile import MAGIC, VERSION
    from ssrloc.compression.framing import Reader, Writer

    r = Reader(src.read_bytes(), str(src))
    r.start(MAGIC, (VERSION,), "codec")
    header, params = r.json("header"), r.tensors()
    if header_fn:
        header_fn(header)
    if params_fn:
        params_fn(params)
    dst.write_bytes(Writer(MAGIC, VERSION).json(header).tensors(params).finish())


def _strict_json(text: str) -> str | None:
    """Every JSON line a command printed parses with a strict parser (no bare NaN / Infinity), else why not."""
    def refuse(constant):
        raise ValueError(f"bare {constant}")

    for line in text.splitlines():
        if line.startswith("{"):
            try:
                json.loads(line, parse_constant=refuse)
            except ValueError as e:
                return f"--json line is not strict JSON ({e})"
    return None


def lies(c: list[Case], f: dict[str, Path], work: Path, fresh_out, ctr_case, ds_case, k_case, arg, out: Path) -> None:
    """Inputs that are well-formed but wrong (valid checksums, lying contents), work that must stay bounded,
    and settings every command validates the same way."""
    import vpr_fixtures

    ds, omap, pca, codec, shared = f["ds"], f["map"], f["pca"], f["codec"], f["shared"]

    def lie(name, fn):
        ctr_case(f"lie-{name}", lambda s, d: _forge(s, d, params_fn=fn))

    def swap(p):
        for k in [k for k in p if k.startswith("q.lo")]:
            hk = "q.hi" + k[4:]
            p[k], p[hk] = p[hk].copy(), p[k].copy()

    lie("range-empty", lambda p: [p.__setitem__("q.hi" + k[4:], p[k].copy()) for k in list(p) if k.startswith("q.lo")])
    lie("range-inverted", swap)
    lie("components-1e30", lambda p: p.__setitem__("pca.components", p["pca.components"] * np.float32(1e30)))
    lie("mean-3e38", lambda p: p.__setitem__("pca.mean", np.full_like(p["pca.mean"], 3e38)))
    lie("range-1e30", lambda p: [p.__setitem__(k, p[k] * np.float32(1e30)) for k in list(p) if k.startswith("q.")])
    lie("prior-mode-out-of-range", lambda p: [p.__setitem__(k, p[k] + 1000) for k in list(p) if k.startswith("q.mode")])
    for name, fn in (("feature-backend", lambda h: h.__setitem__("feature_backend", "efficientnet-lite0")),
                     ("text-model", lambda h: h.__setitem__("text_model", "f" * 64)),
                     ("vector-code", lambda h: h.__setitem__("vector_code", "fixed")),
                     ("range-empty", None)):
        bad = work / f"lie-codec-{name}.ssrc"
        pf = (lambda p: [p.__setitem__("q.hi" + k[4:], p[k].copy()) for k in list(p) if k.startswith("q.lo")]) \
            if name == "range-empty" else None
        c.append(Case(f"lie/codec-{name}", ["localize", str(ds), "--map", str(shared), "--codec", str(bad), "--quiet",
                                            "--particles", "200"],
                      prepare=lambda bad=bad, fn=fn, pf=pf: _forge_codec(codec, bad, fn, pf), inputs=[shared]))
    # datasets whose every file parses but whose contents are impossible
    ds_case("query-times-decreasing", lambda r: (r / "query" / "times.txt").write_text(
        "".join(f"{t}\n" for t in reversed(range(len((r / "query" / "times.txt").read_text().split()))))))
    ds_case("scene-json-seed-string", lambda r: _edit_json(r / "scene.json", lambda d: _set(d, "seed", "seven")))
    ds_case("scene-json-traversal-dotdot", lambda r: _edit_json(r / "scene.json", lambda d: _set(d, "traversals",
                                                                                                ["../map", "query"])))
    calib = (f["kds"] / "sequences/00/calib.txt").read_text()
    p2 = next(line for line in calib.splitlines() if line.startswith("P2:"))
    k_case("calib-p2-twice", lambda r: (r / "sequences/00/calib.txt").write_text(calib + p2.replace("P2:", "P2:") + "\n"))
    bomb_map = work / "lie-map-crop-bomb"

    def bomb_crop():
        _copy(omap, bomb_map)
        crop = next(iter(sorted((bomb_map / "crops").glob("*.png"))))
        _image(crop, "bomb")
    arg("lie-map-crop-bomb", ["compress", str(bomb_map), "--method", "pca-image", "--dims", "4", "--out",
                              str(work / "o.ssrz"), "--overwrite"], prepare=bomb_crop)
    # localizing on the traversal the map was built from: allowed, but said
    c.append(Case("lie/localize-on-the-map-traversal", ["localize", str(ds), "--map", str(pca), "--traversal", "map",
                                                        "--quiet", "--particles", "200", "--json"], "ok", fresh_out,
                  [ds, pca], lambda text: None if "the traversal the map is built from" in text else "no note"))
    c.append(Case("lie/localize-other-features", ["localize", str(ds), "--map", str(pca), "--features",
                                                  "efficientnet-lite0", "--quiet"], prepare=fresh_out, inputs=[ds, pca]))
    # place-recognition sets: read by name, values checked, positives required
    vpr = ["--features", "efficientnet-lite0", "--methods", "pca-image", "--dims", "4", "--quiet", "--json"]

    def pitts(name, **kw):
        root = work / f"lie-pitts-{name}"

        def prep():
            shutil.rmtree(root, ignore_errors=True)
            vpr_fixtures.make_pitts(root)
            if kw:
                import scipy.io

                mat = root / "datasets" / "pitts30k_test.mat"
                s = scipy.io.loadmat(str(mat))["dbStruct"].reshape(-1)[0]
                names = lambda cell: [str(np.asarray(x).reshape(-1)[0]) for x in np.asarray(cell).reshape(-1)]  # noqa: E731
                vpr_fixtures.dbstruct(mat, names(s["dbImageFns"]), np.asarray(s["utmDb"]).T, names(s["qImageFns"]),
                                      np.asarray(s["utmQ"]).T + kw.get("shift", 0.0), **{k: v for k, v in kw.items()
                                                                                         if k != "shift"})
            fresh_out()
        return root, prep

    for name, kw, expect in (("reversed-fields", dict(reverse_fields=True), "ok"), ("thr-nan", dict(pos_m=float("nan")), "error"),
                             ("thr-negative", dict(pos_m=-5.0), "error"), ("no-threshold", dict(drop="posDistThr"), "error"),
                             ("no-positive", dict(shift=1e5), "error")):
        root, prep = pitts(name, **kw)
        c.append(Case(f"lie/vpr-pitts-{name}", ["vpr", str(root), "--out", str(out)] + vpr, expect, prep, [],
                      (lambda text: _strict_json(text)) if expect == "ok" else None))
    for name, edit in (("dotdot", lambda t: t.replace("img/WOMEN", "../WOMEN", 1)),
                       ("duplicate", lambda t: t + t.splitlines()[-1] + "\n")):
        root = work / f"lie-inshop-{name}"

        def prep(root=root, edit=edit):
            shutil.rmtree(root, ignore_errors=True)
            vpr_fixtures.make_inshop(root)
            lst = root / "list_eval_partition.txt"
            lst.write_text(edit(lst.read_text()))
            fresh_out()
        c.append(Case(f"lie/vpr-inshop-{name}", ["vpr", str(root), "--out", str(out)] + vpr, prepare=prep))
    sop = work / "lie-sop-singletons"

    def prep_sop():
        shutil.rmtree(sop, ignore_errors=True)
        vpr_fixtures.make_sop(sop)
        lst = sop / "Ebay_test.txt"
        rows = lst.read_text().splitlines()
        lst.write_text("\n".join(rows[:1] + [" ".join([r.split()[0], r.split()[0], *r.split()[2:]]) for r in rows[1:]]) + "\n")
        fresh_out()
    c.append(Case("lie/vpr-sop-every-class-one-image", ["vpr", str(sop), "--out", str(out)] + vpr, prepare=prep_sop))
    # distributed training fails fast and in one line
    tc = ["train-codec", "--maps", str(omap), "--quiet", "--out", str(work / "t.ssrc")]
    c.append(Case("lie/train-rendezvous-unreachable", tc + ["--init-method", "tcp://127.0.0.1:9", "--rank", "1",
                                                            "--world-size", "2", "--timeout", "1"], inputs=[omap]))
    for v in ("inf", "nan", "0", "-5"):
        c.append(Case(f"lie/train-timeout-{v}", tc + ["--federated", "2", "--timeout", v], inputs=[omap]))
    for flags in (["--tau", "inf"], ["--noise", "-1"], ["--text-weight", "nan"]):
        c.append(Case("lie/train" + "".join(flags), tc + flags, inputs=[omap]))
    # settings: one rule per field, the same for a TOML profile and the command line
    for name, toml, expect in (("inf", "[replica.filter]\nobs_sigma_m = inf\n", "error"),
                               ("fractional-int", "[replica.mapper]\nmin_detections = 2.5\n", "error"),
                               ("other-kind-typo", "[kitti.filtre]\nobs_sigma_m = 1.0\n", "error"),
                               ("min-points-inf", "[replica.perception]\nmin_points = inf\n", "error"),
                               ("negative-log-weight", "[replica.filter]\ninject_logweight = -20\n", "ok"),
                               ("ssr-section", "[replica.ssr]\ntau_teacher = 0.5\n", "ok")):
        prof = work / f"lie-profile-{name}.toml"

        def prep(prof=prof, toml=toml):
            prof.write_text(toml)
            fresh_out()
        c.append(Case(f"lie/profile-{name}", ["localize", str(ds), "--map", str(pca), "--profile", str(prof), "--quiet",
                                              "--particles", "200", "--json"], expect, prep, [ds, pca],
                      (lambda text: _strict_json(text)) if expect == "ok" else None))
    arg("lie-device-tpu", ["map", str(ds), "--out", str(out), "--device", "tpu:0"], inputs=[ds])
    arg("lie-ray-empty", ["eval", str(ds), "--out", str(out), "--ray", "", "--methods", "pca-image", "--dims", "4"],
        inputs=[ds])
    arg("lie-eval-dataset-scenes", ["eval", str(ds), "--out", str(out), "--scenes", "3", "--methods", "pca-image",
                                    "--dims", "4"], inputs=[ds])
    # strict JSON from a run whose result has NaN figures (controls have no recall)
    c.append(Case("lie/eval-json-strict", ["eval", str(ds), "--out", str(out), "--methods", "pca-image", "--dims", "4",
                                           "--seeds", "1", "--particles", "100", "--mode", "tracking", "--quiet", "--json"],
                  "ok", fresh_out, [ds], _strict_json))


def _rec(r, **kw):
    from dataclasses import replace

    return replace(r, **kw)


def _dup_ids(src: Path, dst: Path) -> None:
    c = from_bytes(src.read_bytes())
    recs = list(c.records)
    recs[1] = _rec(recs[1], id=recs[0].id)
    dst.write_bytes(to_bytes(c.header, c.params, recs))


def _truncate(p: Path) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: len(b) // 2])


def _image(p: Path, how: str) -> None:
    from PIL import Image

    im = Image.open(p)
    w, h = im.size
    if how == "L8":
        Image.new("L", (w, h), 100).save(p, format="PNG")
    elif how == "small16":
        Image.fromarray(np.full((h // 2, w // 2), 3000, np.uint16)).save(p, format="PNG")
    elif how == "smallrgb":
        Image.new("RGB", (w // 2, h // 2), (10, 20, 30)).save(p, format="JPEG")
    elif how == "bomb":  # a tiny file that decodes to 40000 x 40000 pixels
        import struct

        def chunk(t, d):
            return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
        raw = zlib.compress(b"\0" * ((40000 * 2 + 1) * 400), 9)
        p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 40000, 40000, 16, 0, 0, 0, 0))
                      + chunk(b"IDAT", raw) + chunk(b"IEND", b""))


def _caption_rejection_s(cases_dir: Path) -> float:
    """Decode time of the forged-caption container, LM already loaded (what a user waits for the error)."""
    from ssrloc import CodecError, ContainerError
    from ssrloc.compression import decode_captions, read_container
    from ssrloc.experiments.localize import caption_codec

    c = read_container(cases_dir / "ctr-caption-garbage.ssrz")
    codec = caption_codec(c)
    t = time.perf_counter()
    try:
        decode_captions(c, codec)
    except (CodecError, ContainerError):
        return time.perf_counter() - t
    raise SystemExit("a forged caption stream decoded")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/ssrloc-fuzz", help="scratch folder (fixtures are reused)")
    ap.add_argument("--only", default="", help="run the cases whose name contains this")
    ap.add_argument("--json", help="write every outcome here")
    a = ap.parse_args()
    work = Path(a.work)
    f = build_fixtures(work / "fixtures")
    todo = [x for x in cases(f, work / "cases") if a.only in x.name]
    (work / "cases").mkdir(parents=True, exist_ok=True)
    outcomes = []
    for i, case in enumerate(todo):
        o = run_case(case)
        outcomes.append(o)
        if o.kind not in ("named", "ok"):
            print(f"[{i + 1}/{len(todo)}] {o.kind:13s} {o.name}  rc={o.rc}  {o.message}", flush=True)
    counts = {k: sum(o.kind == k for o in outcomes) for k in
              ("named", "ok", "misnamed", "traceback", "silent", "hang", "false-alarm", "input-changed")}
    slow = max(outcomes, key=lambda o: o.seconds)
    print(f"{len(outcomes)} cases: " + ", ".join(f"{k} {v}" for k, v in counts.items())
          + f"; slowest {slow.name} {slow.seconds:.1f} s")
    if "ssr" in f and (work / "cases" / "ctr-caption-garbage.ssrz").is_file():
        print(f"corrupt caption streams (LM loaded): rejected in {_caption_rejection_s(work / 'cases'):.2f} s")
    if a.json:
        Path(a.json).write_text(json.dumps([o.__dict__ for o in outcomes], indent=1))
    return 0 if counts["named"] + counts["ok"] == len(outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
