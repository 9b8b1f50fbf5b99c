"""Place recognition / image retrieval: the ranking metrics against a hand-made case and an independent
computation, and miniature fixtures in the real Pittsburgh30k, Tokyo 24/7, In-Shop and SoP layouts read
back and run end to end through `run_vpr` (efficientnet-lite0 on the fixture's JPEGs)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ssrloc import DatasetError, UsageError
from ssrloc.cli import main
from ssrloc.compression import ranking_metrics
from ssrloc.experiments.vpr import run_vpr
from ssrloc.scenes.vpr import read_vpr_dataset


def test_ranking_metrics_on_a_hand_made_5x5_case():
    """5 queries x 5 database images. Rankings (by similarity) and positives, worked by hand:
    q0: ranks [0 1 2 3 4], positives {0}      -> hit@1; AP@5 = 1
    q1: ranks [2 0 1 3 4], positives {0, 1}   -> miss@1, hit@5; AP@5 = (1/2 + 2/3) / 2 = 7/12
    q2: ranks [4 3 2 1 0], positives {0}      -> hit only at rank 5; AP@5 = 1/5
    q3: ranks [1 3 0 2 4], positives {3, 4}   -> miss@1, hit@2; AP@5 = (1/2 + 2/5) / 2 = 9/20
    q4: no positive                            -> skipped"""
    order = [[0, 1, 2, 3, 4], [2, 0, 1, 3, 4], [4, 3, 2, 1, 0], [1, 3, 0, 2, 4], [0, 1, 2, 3, 4]]
    sim = np.zeros((5, 5))
    for q, o in enumerate(order):
        sim[q, o] = [0.9, 0.7, 0.5, 0.3, 0.1]
    pos = np.zeros((5, 5), bool)
    pos[0, 0] = pos[1, [0, 1]] = pos[2, 0] = pos[3, [3, 4]] = True
    r = ranking_metrics(sim, pos, (1, 5))
    assert r["queries"] == 4 and r["queries_without_positive"] == 1
    assert r["recall@1"] == pytest.approx(1 / 4)
    assert r["recall@5"] == pytest.approx(1.0)
    assert r["map@5"] == pytest.approx((1 + 7 / 12 + 1 / 5 + 9 / 20) / 4)
    assert r["map@1"] == pytest.approx(1 / 4)  # AP@1 = rel_1 / min(n_pos, 1)
    # an independent computation: loops over the sorted lists
    for k in (1, 2, 3, 5):
        aps, hits = [], []
        for q in range(4):
            ranked = sorted(range(5), key=lambda n: -sim[q, n])[:k]
            rel = [pos[q, n] for n in ranked]
            hits.append(any(rel))
            aps.append(sum(sum(rel[:i + 1]) / (i + 1) for i in range(k) if rel[i]) / min(pos[q].sum(), k))
        rk = ranking_metrics(sim, pos, (k,))
        assert rk[f"recall@{k}"] == pytest.approx(np.mean(hits)) and rk[f"map@{k}"] == pytest.approx(np.mean(aps))
    with pytest.raises(ValueError, match="differ"):
        ranking_metrics(sim, pos[:4])


def _place_image(place: int, view: int, size: int = 64) -> np.ndarray:
    """A textured image per place; views of one place differ by a shift and noise."""
    g = np.random.default_rng(place)
    tint = g.uniform(0, 255, 3)  # each place has its own colours and its own block texture
    base = (0.6 * tint + 0.4 * g.uniform(0, 255, (size // 8, size // 8, 3))).repeat(8, 0).repeat(8, 1)
    img = np.roll(base, view * 3, axis=1) + np.random.default_rng(1000 * place + view).normal(0, 12, base.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _save(path: Path, img: np.ndarray) -> str:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path, quality=95)
    return str(path)


def _dbstruct(path: Path, db: list[str], utm_db: np.ndarray, q: list[str], utm_q: np.ndarray) -> None:
    from scipy.io import savemat

    cell = lambda names: np.array([[n] for n in names], dtype=object)  # noqa: E731
    struct = {"whichSet": "test", "dbImage": cell(db), "utmDb": utm_db.T, "qImage": cell(q), "utmQ": utm_q.T,
              "numImages": len(db), "numQueries": len(q), "posDistThr": 25.0, "posDistSqThr": 625.0,
              "nonTrivPosDistSqThr": 100.0}
    path.parent.mkdir(parents=True, exist_ok=True)
    savemat(str(path), {"dbStruct": struct})


def make_pitts(root: Path, tokyo: bool = False) -> Path:
    places = 4
    db, q, utm_db, utm_q = [], [], [], []
    for p in range(places):
        xy = np.array([585000.0 + 100 * p, 4477000.0])
        for v in range(2):
            name = f"{p:03d}/{p:03d}{v}_pitch1_yaw{v + 1}.jpg"
            _save(root / ("database_gsv_vga" if tokyo else "images") / name, _place_image(p, v))
            db.append(name)
            utm_db.append(xy + [v * 5.0, 0])
        name = f"{p:03d}/q{p:03d}.jpg"
        _save(root / "queries_real" / name, _place_image(p, 5))
        q.append(name)
        utm_q.append(xy + [3.0, 4.0])
    mat = root / "tokyo247.mat" if tokyo else root / "datasets" / "pitts30k_test.mat"
    _dbstruct(mat, db, np.array(utm_db), q, np.array(utm_q))
    return root


def make_inshop(root: Path) -> Path:
    rows = []
    for item in range(4):
        for v, status in enumerate(("gallery", "gallery", "query")):
            name = f"img/WOMEN/Dresses/id_{item:08d}/0{v}_1_front.jpg"
            _save(root / name, _place_image(10 + item, v))
            rows.append(f"{name} id_{item:08d} {status}")
    (root / "list_eval_partition.txt").write_text(f"{len(rows)}\nimage_name item_id evaluation_status\n" + "\n".join(rows) + "\n")
    return root


def make_sop(root: Path) -> Path:
    rows = ["image_id class_id super_class_id path"]
    i = 0
    for cls in range(4):
        for v in range(2):
            i += 1
            name = f"bicycle_final/{111085122871 + cls}_{v}.JPG"
            _save(root / name, _place_image(20 + cls, v))
            rows.append(f"{i} {cls + 1} 1 {name}")
    (root / "Ebay_test.txt").write_text("\n".join(rows) + "\n")
    return root


LAYOUTS = {"pitts30k": make_pitts, "tokyo247": lambda r: make_pitts(r, tokyo=True), "inshop": make_inshop, "sop": make_sop}


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_real_layout_fixture_loads_and_runs_end_to_end_through_ssrloc_vpr(layout, tmp_path, capsys):
    root = LAYOUTS[layout](tmp_path / layout)
    v = read_vpr_dataset(root)
    assert v.layout == layout
    n_db, n_q = {"pitts30k": (8, 4), "tokyo247": (8, 4), "inshop": (8, 4), "sop": (8, 8)}[layout]
    assert (len(v.db), len(v.queries)) == (n_db, n_q) and v.positives.shape == (n_q, n_db)
    assert v.positives.sum(1).tolist() == [2] * n_q if layout != "sop" else v.positives.sum(1).tolist() == [1] * 8
    assert v.db[0]().dtype == np.uint8 and v.db[0]().shape == (64, 64, 3)
    assert main(["vpr", str(root), "--out", str(tmp_path / "report"), "--captions", "none", "--methods",
                 "full,pca-image,ssr,jpeg", "--dims", "2,4", "--qualities", "jpeg:20,90", "--text-codec", "zlib",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = list(csv.DictReader(open(tmp_path / "report" / "results.csv")))
    assert {r["method"] for r in rows} == {"full", "pca-image", "ssr", "jpeg"}
    full = next(r for r in rows if r["method"] == "full")
    assert float(full["bytes_per_element"]) == 1280 * 4 and full["k"] == "10" and full["bits"] == "32"
    assert float(full["recall_at_1"]) >= 0.75, full  # the places are told apart by the real CNN
    jpeg = [float(r["bytes_per_element"]) for r in rows if r["method"] == "jpeg"]
    assert jpeg[0] < jpeg[1]  # quality 20 is smaller than 90
    for f in ("results.md", "map_vs_kb.png", "r1_vs_kb.png"):
        assert (tmp_path / "report" / f).stat().st_size > 100
    assert s["database"] == n_db and s["queries"] == n_q and len(s["rows"]) == len(rows)


def test_missing_files_are_named_dataset_errors(tmp_path):
    root = make_pitts(tmp_path / "p")
    (root / "queries_real" / "002" / "q002.jpg").unlink()
    with pytest.raises(DatasetError, match="q002.jpg"):
        read_vpr_dataset(root)
    (root / "datasets" / "pitts30k_test.mat").write_bytes(b"MATLAB 5.0 truncated")
    with pytest.raises(DatasetError, match="pitts30k_test.mat"):
        read_vpr_dataset(root)
    with pytest.raises(DatasetError, match="pitts30k_val.mat: missing"):
        read_vpr_dataset(root, split="val")
    sop = make_sop(tmp_path / "s")
    (sop / "Ebay_test.txt").write_text("image_id class_id super_class_id path\n1 x 1 a.JPG\n")
    with pytest.raises(DatasetError, match="Ebay_test.txt: class_id"):
        read_vpr_dataset(sop)
    with pytest.raises(DatasetError, match="not a place-recognition dataset layout"):
        read_vpr_dataset(tmp_path)
    with pytest.raises(UsageError, match="^captions: sim"):
        run_vpr(dataset=make_inshop(tmp_path / "i"), out=tmp_path / "r", captions="sim", methods=["ssr"], dims=[2])
    assert not (tmp_path / "r").exists()
