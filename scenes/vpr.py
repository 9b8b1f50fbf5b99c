"""Place-recognition and image-retrieval datasets: one database element per image.

Layouts read as downloaded:
- an `ssrloc scene` dataset (or any dataset `load_dataset` reads): database = the map traversal's frames,
  queries = the query traversal's; positives by ground-truth camera distance and heading;
- Pittsburgh30k: `datasets/pitts30k_{train,val,test}.mat` (NetVLAD `dbStruct`), database images under the
  root or `images/`, queries under `queries_real/`; positives within `posDistThr` (25 m) in UTM;
- Tokyo 24/7: `tokyo247.mat` (the same `dbStruct`), database under the root, `images/` or
  `database_gsv_vga/`, queries under `queries_real/`, `247query_subset_v2/` or `query/`;
- DeepFashion In-Shop: `list_eval_partition.txt` (+ `img/`): queries = "query" rows, database = "gallery"
  rows; positives share the item id;
- Stanford Online Products: `Ebay_test.txt` (+ the class folders): every image queries all the others;
  positives share the class (product) id.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ssrloc.core.errors import DatasetError
from ssrloc.core.images import read_image

VPR_LAYOUTS = ("ssrloc dataset", "pitts30k", "tokyo247", "inshop", "sop")


@dataclass
class VPRDataset:
    """db / query images as loaders (index -> (H, W, 3) uint8), and the positives (K, N) bool."""

    name: str
    layout: str
    db: list[Callable[[], np.ndarray]]
    queries: list[Callable[[], np.ndarray]]
    positives: np.ndarray
    db_captions: Callable[[np.random.Generator], list[str]] | None = None  # `sim` captions (simulated scenes only)
    query_captions: Callable[[np.random.Generator], list[str]] | None = None
    notes: dict = field(default_factory=dict)


def _image_loader(path: Path) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        return read_image(path, "dataset", rgb=True)
    return load


def _find(root: Path, name: str, folders: tuple[str, ...], what: str) -> Path:
    for f in folders:
        p = root / f / name if f else root / name
        if p.is_file():
            return p
    where = ", ".join(str(root / f) if f else str(root) for f in folders)
    raise DatasetError(f"{root}: {what} image {name!r} not found under {where}")


def _strings(cell) -> list[str]:
    """A MATLAB cell array of strings as loadmat returns it -> list of str."""
    out = []
    for f in np.asarray(cell, dtype=object).reshape(-1):
        while isinstance(f, np.ndarray):
            f = f.reshape(-1)[0] if f.size else ""
        out.append(str(f))
    return out


# The released NetVLAD files (pitts30k_*.mat, tokyo247.mat; NetVLAD's dbPitts.m reads db.dbImageFns) name the image
# lists dbImageFns / qImageFns; pytorch-NetVlad's Python namedtuple calls them dbImage / qImage: both are read.
DBSTRUCT_ALIASES = {"dbImage": ("dbImageFns", "dbImage"), "qImage": ("qImageFns", "qImage")}
DBSTRUCT_FIELDS = ("dbImageFns", "utmDb", "qImageFns", "utmQ", "posDistThr")


def read_dbstruct(path: Path) -> dict:
    """NetVLAD's dbStruct (.mat), read by field name (whichSet, dbImageFns, utmDb (2, N), qImageFns, utmQ (2, K),
    numImages, numQueries, posDistThr, ...; the order of the fields is the file's business; dbImage / qImage, the
    namedtuple's names, are read too). Values are checked: finite
    coordinates, a positive distance threshold, unique image names that stay inside the dataset folder."""
    from scipy.io import loadmat

    if not path.is_file():
        raise DatasetError(f"{path}: missing (the dataset's dbStruct .mat file)")
    try:
        raw = loadmat(str(path))["dbStruct"]
    except KeyError:
        raise DatasetError(f"{path}: has no 'dbStruct' variable (not a NetVLAD dataset file)") from None
    except Exception as e:  # scipy raises its own errors on truncated / non-.mat files
        raise DatasetError(f"{path}: unreadable .mat file ({type(e).__name__})") from None
    names = raw.dtype.names or ()
    found = {k: next((a for a in aliases if a in names), None) for k, aliases in DBSTRUCT_ALIASES.items()}
    missing = [" or ".join(DBSTRUCT_ALIASES[k]) for k, v in found.items() if v is None] + \
        [f for f in ("utmDb", "utmQ", "posDistThr") if f not in names]
    if missing:
        raise DatasetError(f"{path}: dbStruct lacks the field(s) {', '.join(missing)} (has {', '.join(names) or 'none'})")
    try:
        rec = raw.reshape(-1)[0]
        db, q = _strings(rec[found["dbImage"]]), _strings(rec[found["qImage"]])
        utm_db, utm_q = np.asarray(rec["utmDb"], np.float64).T, np.asarray(rec["utmQ"], np.float64).T
        thr = np.asarray(rec["posDistThr"], np.float64).reshape(-1)
    except (ValueError, IndexError, TypeError) as e:
        raise DatasetError(f"{path}: dbStruct fields of the wrong kind ({type(e).__name__}: {e})") from None
    if utm_db.shape != (len(db), 2) or utm_q.shape != (len(q), 2):
        raise DatasetError(f"{path}: {len(db)} database / {len(q)} query names but UTM arrays "
                           f"{utm_db.shape} / {utm_q.shape}")
    if len(thr) != 1 or not np.isfinite(thr[0]) or thr[0] <= 0:
        raise DatasetError(f"{path}: posDistThr {thr.tolist()[:3]} is not one positive distance in metres")
    if not (np.all(np.isfinite(utm_db)) and np.all(np.isfinite(utm_q))):
        raise DatasetError(f"{path}: utmDb / utmQ hold non-finite coordinates")
    for what, names_ in (("dbImage", db), ("qImage", q)):
        check_image_names(names_, f"{path}: {what}")
    return {"db": db, "q": q, "utm_db": utm_db, "utm_q": utm_q, "pos_m": float(thr[0])}


def check_image_names(names: list[str], where: str) -> None:
    """Image names of a dataset list: relative paths inside the dataset (no '..', not absolute), each once."""
    seen = set()
    for i, n in enumerate(names):
        parts = Path(n).parts
        if not n or Path(n).is_absolute() or ".." in parts:
            raise DatasetError(f"{where}: entry {i} {n[:60]!r} is not a relative path inside the dataset")
        if n in seen:
            raise DatasetError(f"{where}: entry {i} {n[:60]!r} appears twice")
        seen.add(n)


def _geo_positives(utm_q: np.ndarray, utm_db: np.ndarray, radius_m: float) -> np.ndarray:
    return np.linalg.norm(utm_q[:, None, :] - utm_db[None, :, :], axis=2) <= radius_m


def _netvlad(root: Path, mat: Path, layout: str, db_dirs: tuple[str, ...], q_dirs: tuple[str, ...],
             radius_m: float | None) -> VPRDataset:
    s = read_dbstruct(mat)
    r = s["pos_m"] if radius_m is None else radius_m
    db = [_image_loader(_find(root, n, db_dirs, "database")) for n in s["db"]]
    q = [_image_loader(_find(root, n, q_dirs, "query")) for n in s["q"]]
    return VPRDataset(f"{layout}:{root.name}", layout, db, q, _geo_positives(s["utm_q"], s["utm_db"], r),
                      notes={"positive_m": r, "file": str(mat)})


def read_inshop(root: Path) -> VPRDataset:
    path = root / "list_eval_partition.txt"
    rows = _table(path, 3, header_lines=2)
    q = [(n, item) for n, item, status in rows if status == "query"]
    g = [(n, item) for n, item, status in rows if status == "gallery"]
    if not q or not g:
        raise DatasetError(f"{path}: needs 'query' and 'gallery' rows (found {len(q)} / {len(g)})")
    check_image_names([n for n, _ in q], f"{path}: query rows")
    check_image_names([n for n, _ in g], f"{path}: gallery rows")
    pos = np.array([i for _, i in q])[:, None] == np.array([i for _, i in g])[None, :]
    return VPRDataset(f"inshop:{root.name}", "inshop", [_image_loader(_find(root, n, ("",), "gallery")) for n, _ in g],
                      [_image_loader(_find(root, n, ("",), "query")) for n, _ in q], pos, notes={"file": str(path)})


def read_sop(root: Path, split: str = "test") -> VPRDataset:
    path = root / f"Ebay_{split}.txt"
    rows = _table(path, 4, header_lines=1)
    try:
        labels = np.array([int(r[1]) for r in rows])
    except ValueError as e:
        raise DatasetError(f"{path}: class_id must be an integer ({e})") from None
    check_image_names([r[3] for r in rows], str(path))
    images = [_image_loader(_find(root, r[3], ("",), "product")) for r in rows]
    pos = labels[:, None] == labels[None, :]
    np.fill_diagonal(pos, False)  # an image is not its own positive: leave-one-out retrieval
    return VPRDataset(f"sop:{root.name}", "sop", images, images, pos, notes={"file": str(path), "leave_one_out": True})


def _table(path: Path, columns: int, header_lines: int) -> list[list[str]]:
    if not path.is_file():
        raise DatasetError(f"{path}: missing")
    rows = []
    for i, line in enumerate(path.read_text(errors="replace").splitlines()):
        if i < header_lines or not line.strip():
            continue
        parts = line.split()
        if len(parts) != columns:
            raise DatasetError(f"{path}:{i + 1}: expected {columns} columns, got {len(parts)}")
        rows.append(parts)
    if not rows:
        raise DatasetError(f"{path}: no rows")
    return rows


def read_vpr_dataset(path: Path, *, split: str = "test", radius_m: float | None = None) -> VPRDataset:
    """Detect the layout of `path` and read it (see the module docstring). split: Pittsburgh's
    train | val | test .mat, SoP's train | test list."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    if (root / "datasets").is_dir() and any((root / "datasets").glob("pitts30k_*.mat")):
        return _netvlad(root, root / "datasets" / f"pitts30k_{split}.mat", "pitts30k", ("", "images"),
                        ("queries_real",), radius_m)
    if (root / "tokyo247.mat").is_file():
        return _netvlad(root, root / "tokyo247.mat", "tokyo247", ("", "images", "database_gsv_vga"),
                        ("queries_real", "247query_subset_v2", "query"), radius_m)
    if (root / "list_eval_partition.txt").is_file():
        return read_inshop(root)
    if any((root / f"Ebay_{s}.txt").is_file() for s in ("train", "test")):
        return read_sop(root, split)
    raise DatasetError(f"{root}: not a place-recognition dataset layout (looked for datasets/pitts30k_*.mat, "
                       "tokyo247.mat, list_eval_partition.txt, Ebay_test.txt); ssrloc datasets are read by "
                       "experiments.vpr")
