"""Place recognition / image retrieval: the ranking metrics against a hand-made case and an independent
computation, and miniature fixtures in the real Pittsburgh30k, Tokyo 24/7, In-Shop and SoP layouts read
back and run end to end through `run_vpr` (efficientnet-lite0 on the fixture's JPEGs)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from ssrloc import DatasetError, UsageError
from ssrloc.cli import main
from ssrloc.compression import ranking_metrics
from ssrloc.experiments.vpr import run_vpr
from ssrloc.scenes.vpr import read_vpr_dataset

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
from vpr_fixtures import dbstruct, make_inshop, make_pitts, make_sop  # noqa: E402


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


@pytest.mark.parametrize("tokyo", [False, True], ids=["pitts30k", "tokyo247"])
def test_the_released_dbstruct_field_names_read_and_give_the_namedtuples_metrics(tokyo, tmp_path, capsys):
    """NetVLAD's released .mat files name the image lists dbImageFns / qImageFns (the reader required the
    namedtuple's dbImage / qImage and refused the real files); both layouts read, and `ssrloc vpr` gives the same
    metrics on each."""
    from ssrloc.scenes.vpr import read_dbstruct

    rel = tmp_path / "tokyo247.mat" if tokyo else tmp_path / "datasets" / "pitts30k_test.mat"
    results = {}
    for names in ("released", "namedtuple"):
        root = make_pitts(tmp_path / names, tokyo=tokyo, names=names)
        fields = read_dbstruct(root / rel.relative_to(tmp_path))
        assert len(fields["db"]) == 8 and len(fields["q"]) == 4
        assert main(["vpr", str(root), "--out", str(tmp_path / f"r-{names}"), "--captions", "none", "--methods",
                     "full,pca-image", "--dims", "2", "--quiet"]) == 0
        capsys.readouterr()
        rows = list(csv.DictReader(open(tmp_path / f"r-{names}" / "results.csv")))
        assert json.loads((tmp_path / f"r-{names}" / "settings.json").read_text())["command"][:2] == ["ssrloc", "vpr"]
        results[names] = [(r["method"], r["dims"], r["recall_at_1"], r["map_at_k"]) for r in rows]
    assert results["released"] == results["namedtuple"] and len(results["released"]) == 2


def test_dbstruct_is_read_by_field_name_and_its_values_are_checked(tmp_path):
    """A dbStruct whose fields come in another order reads the same (it used to be read by position: a distance
    threshold taken for the radius made every method score R@1 1.00); a missing field, a NaN or negative
    threshold, non-finite coordinates and names leaving the dataset are named errors."""
    from ssrloc.scenes.vpr import read_dbstruct

    db, q = ["a/1.jpg", "a/2.jpg"], ["q/1.jpg"]
    utm_db, utm_q = np.array([[0.0, 0.0], [100.0, 0.0]]), np.array([[3.0, 4.0]])
    dbstruct(tmp_path / "ok.mat", db, utm_db, q, utm_q)
    dbstruct(tmp_path / "rev.mat", db, utm_db, q, utm_q, reverse_fields=True)
    a, b = read_dbstruct(tmp_path / "ok.mat"), read_dbstruct(tmp_path / "rev.mat")
    assert a["db"] == b["db"] == db and a["pos_m"] == b["pos_m"] == 25.0
    np.testing.assert_array_equal(a["utm_db"], b["utm_db"])
    for name, kw, needle in (("drop", dict(drop="posDistThr"), "lacks the field"), ("nan", dict(pos_m=float("nan")), "posDistThr"),
                             ("neg", dict(pos_m=-1.0), "posDistThr")):
        dbstruct(tmp_path / f"{name}.mat", db, utm_db, q, utm_q, **kw)
        with pytest.raises(DatasetError, match=needle):
            read_dbstruct(tmp_path / f"{name}.mat")
    dbstruct(tmp_path / "inf.mat", db, np.array([[0.0, np.inf], [1.0, 0.0]]), q, utm_q)
    with pytest.raises(DatasetError, match="non-finite"):
        read_dbstruct(tmp_path / "inf.mat")
    for names, needle in ((["../x.jpg", "a/2.jpg"], "inside the dataset"), (["a/1.jpg", "a/1.jpg"], "twice")):
        dbstruct(tmp_path / "n.mat", names, utm_db, q, utm_q)
        with pytest.raises(DatasetError, match=needle):
            read_dbstruct(tmp_path / "n.mat")
