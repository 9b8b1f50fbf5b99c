"""Miniature place-recognition datasets in the real on-disk layouts (Pittsburgh30k / Tokyo 24/7 `.mat` dbStruct,
DeepFashion In-Shop, Stanford Online Products): textured images per place, for the tests and the fuzz tool."""

from __future__ import annotations

from pathlib import Path

import numpy as np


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


def dbstruct(path: Path, db: list[str], utm_db: np.ndarray, q: list[str], utm_q: np.ndarray, pos_m: float = 25.0,
             reverse_fields: bool = False, drop: str | None = None, names: str = "released") -> None:
    """NetVLAD's dbStruct .mat as released (pitts30k_test.mat: dbImageFns, qImageFns, numImages, numQueries, ...;
    names "namedtuple": pytorch-NetVlad's dbImage / qImage instead; reverse_fields: the same fields in the opposite
    order; drop: leave one out)."""
    from scipy.io import savemat

    cell = lambda names: np.array([[n] for n in names], dtype=object)  # noqa: E731
    db_key, q_key = ("dbImageFns", "qImageFns") if names == "released" else ("dbImage", "qImage")
    struct = {"whichSet": "test", db_key: cell(db), "utmDb": utm_db.T, q_key: cell(q), "utmQ": utm_q.T,
              "numImages": len(db), "numQueries": len(q), "posDistThr": pos_m, "posDistSqThr": pos_m ** 2,
              "nonTrivPosDistSqThr": 100.0}
    if reverse_fields:
        struct = dict(reversed(list(struct.items())))
    if drop:
        struct.pop(drop)
    path.parent.mkdir(parents=True, exist_ok=True)
    savemat(str(path), {"dbStruct": struct})


def make_pitts(root: Path, tokyo: bool = False, names: str = "released") -> Path:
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
    dbstruct(mat, db, np.array(utm_db), q, np.array(utm_q), names=names)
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


