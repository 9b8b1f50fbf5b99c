"""Procedural object library: ground-truth attributes + a trimesh mesh per object.

Several instances share a class and even a colour but differ in shape parameters, texture and size,
and every object carries a hidden appearance latent: a caption alone cannot tell them apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ssrloc.core.geometry import make_pose, rot_z
from ssrloc.core.vocabulary import COLOURS, LATENT_DIM, PATTERNS

if TYPE_CHECKING:
    import trimesh


@dataclass
class SceneObject:
    """One ground-truth object. size : (3,) metres (x, y, z extent before yaw); position : (3,) base centre."""

    id: int
    cls: str
    colour: str
    rgb: tuple[int, int, int]
    material: str
    size: tuple[float, float, float]
    shape: dict
    pattern: str
    pattern_freq: float
    latent: tuple[float, ...]
    position: tuple[float, float, float]
    yaw: float
    mesh: trimesh.Trimesh = field(repr=False, compare=False, default=None)
    group: int = 0  # > 0: member of a look-alike group (same class, colour, material, shape)

    def to_json(self) -> dict:
        return {
            "id": self.id, "class": self.cls, "colour": self.colour, "rgb": list(self.rgb),
            "material": self.material, "size": [round(s, 4) for s in self.size],
            "shape": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in sorted(self.shape.items())},
            "pattern": self.pattern, "pattern_freq": round(self.pattern_freq, 4),
            "latent": [round(v, 6) for v in self.latent],
            "position": [round(p, 4) for p in self.position], "yaw": round(self.yaw, 6), "group": self.group,
            "centroid": [round(float(c), 4) for c in self.mesh.bounds.mean(axis=0)],
            "extent": [round(float(e), 4) for e in np.ptp(self.mesh.bounds, axis=0)],
        }


def _box(ex, ey, ez, cx=0.0, cy=0.0, cz=0.0) -> trimesh.Trimesh:
    import trimesh  # ~0.3 s with networkx: imported where meshes are built, not by every command
    m = trimesh.creation.box(extents=(ex, ey, ez))
    m.apply_translation((cx, cy, cz + ez / 2))
    return m


def _cyl(r, h, cx=0.0, cy=0.0, cz=0.0, sections=16) -> trimesh.Trimesh:
    import trimesh
    m = trimesh.creation.cylinder(radius=r, height=h, sections=sections)
    m.apply_translation((cx, cy, cz + h / 2))
    return m


def _sphere(r, cx=0.0, cy=0.0, cz=0.0) -> trimesh.Trimesh:
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=2, radius=r)
    m.apply_translation((cx, cy, cz))
    return m


def _cone(r, h, cz=0.0) -> trimesh.Trimesh:
    import trimesh
    m = trimesh.creation.cone(radius=r, height=h, sections=16)
    m.apply_translation((0, 0, cz))
    return m


def _legs(w, d, h, t, inset=0.03):
    return [_box(t, t, h, sx * (w / 2 - inset), sy * (d / 2 - inset)) for sx in (-1, 1) for sy in (-1, 1)]


# Each builder: (rng) -> (size, shape params, parts).  Sizes in metres, local frame, base at z=0.
def _table(rng):
    w, d, h = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.78)
    top = rng.uniform(0.03, 0.06)
    round_top = bool(rng.random() < 0.3)
    parts = [_cyl(min(w, d) / 2, top, cz=h - top, sections=24) if round_top else _box(w, d, top, cz=h - top)]
    parts += _legs(w * (0.7 if round_top else 1), d * (0.7 if round_top else 1), h - top, 0.05)
    return (w, d, h), {"top_thickness": top, "round": round_top}, parts


def _desk(rng):
    w, d, h = rng.uniform(1.1, 1.6), rng.uniform(0.55, 0.75), rng.uniform(0.72, 0.76)
    drawers = int(rng.integers(0, 3))
    parts = [_box(w, d, 0.04, cz=h - 0.04)] + _legs(w, d, h - 0.04, 0.05)
    for i in range(drawers):
        parts.append(_box(0.4, d * 0.9, 0.18, cx=w / 2 - 0.25, cz=h - 0.26 - 0.2 * i))
    return (w, d, h), {"drawers": drawers}, parts


def _chair(rng):
    w, seat_h, back_h = rng.uniform(0.4, 0.55), rng.uniform(0.42, 0.48), rng.uniform(0.35, 0.6)
    parts = [_box(w, w, 0.05, cz=seat_h), _box(w, 0.05, back_h, cy=-w / 2 + 0.025, cz=seat_h + 0.05)]
    parts += _legs(w, w, seat_h, 0.04)
    return (w, w, seat_h + back_h + 0.05), {"back_height": back_h, "seat_height": seat_h}, parts


def _armchair(rng):
    w, d = rng.uniform(0.7, 0.95), rng.uniform(0.7, 0.9)
    arm = rng.uniform(0.1, 0.18)
    parts = [_box(w, d, 0.42), _box(w, 0.18, 0.45, cy=-d / 2 + 0.09, cz=0.42)]
    parts += [_box(arm, d, 0.2, cx=s * (w / 2 - arm / 2), cz=0.42) for s in (-1, 1)]
    return (w, d, 0.87), {"arm_width": arm}, parts


def _sofa(rng):
    w, d = rng.uniform(1.6, 2.4), rng.uniform(0.8, 1.0)
    back = rng.uniform(0.35, 0.5)
    seats = int(rng.integers(2, 4))
    parts = [_box(w, d, 0.4), _box(w, 0.2, back, cy=-d / 2 + 0.1, cz=0.4)]
    parts += [_box(0.18, d, 0.22, cx=s * (w / 2 - 0.09), cz=0.4) for s in (-1, 1)]
    for i in range(seats):
        cw = (w - 0.36) / seats
        parts.append(_box(cw * 0.95, d - 0.25, 0.1, cx=-w / 2 + 0.18 + cw * (i + 0.5), cy=0.1, cz=0.4))
    return (w, d, 0.4 + back), {"seats": seats, "back_height": back}, parts


def _shelf(rng):
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.28, 0.4), rng.uniform(1.2, 2.0)
    n = int(rng.integers(3, 6))
    parts = [_box(0.03, d, h, cx=s * (w / 2 - 0.015)) for s in (-1, 1)]
    parts += [_box(w, d, 0.03, cz=i * (h - 0.03) / (n - 1)) for i in range(n)]
    parts.append(_box(w, 0.02, h, cy=-d / 2 + 0.01))
    return (w, d, h), {"shelves": n}, parts


def _cabinet(rng):
    w, d, h = rng.uniform(0.5, 1.2), rng.uniform(0.4, 0.6), rng.uniform(0.6, 1.4)
    doors = int(rng.integers(1, 3))
    parts = [_box(w, d, h)]
    parts += [_box(0.02, 0.03, 0.12, cx=(i - (doors - 1) / 2) * w / doors * 0.6, cy=d / 2 + 0.01, cz=h * 0.6) for i in range(doors)]
    return (w, d, h), {"doors": doors}, parts


def _bed(rng):
    w, d = rng.uniform(1.0, 1.8), rng.uniform(1.9, 2.1)
    head = rng.uniform(0.4, 0.8)
    parts = [_box(w, d, 0.45), _box(w, 0.08, 0.45 + head, cy=-d / 2 + 0.04), _box(w * 0.8, 0.4, 0.12, cy=-d / 2 + 0.35, cz=0.45)]
    return (w, d, 0.45 + head), {"headboard": head}, parts


def _lamp(rng):
    h, r = rng.uniform(1.2, 1.7), rng.uniform(0.15, 0.25)
    parts = [_cyl(0.15, 0.03), _cyl(0.035, h - 0.25, cz=0.03), _cyl(r, 0.25, cz=h - 0.25)]
    return (2 * r, 2 * r, h), {"shade_radius": r}, parts


def _plant(rng):
    pot_r, pot_h = rng.uniform(0.12, 0.22), rng.uniform(0.2, 0.35)
    foliage = rng.uniform(0.25, 0.45)
    parts = [_cyl(pot_r, pot_h), _sphere(foliage, cz=pot_h + foliage * 0.9)]
    return (2 * foliage, 2 * foliage, pot_h + 1.9 * foliage), {"pot_radius": pot_r, "foliage": foliage}, parts


def _monitor(rng):
    w, h = rng.uniform(0.45, 0.7), rng.uniform(0.3, 0.45)
    parts = [_box(0.2, 0.15, 0.02), _box(0.04, 0.04, 0.12, cz=0.02), _box(w, 0.04, h, cz=0.12)]
    return (w, 0.15, h + 0.12), {"screen_width": w}, parts


def _stool(rng):
    r, h = rng.uniform(0.15, 0.22), rng.uniform(0.45, 0.75)
    parts = [_cyl(r, 0.05, cz=h - 0.05), _cyl(0.05, h - 0.05), _cyl(r * 0.9, 0.02)]
    return (2 * r, 2 * r, h), {"radius": r}, parts


def _vase(rng):
    r, h = rng.uniform(0.06, 0.12), rng.uniform(0.2, 0.45)
    parts = [_cyl(r, h * 0.8), _cyl(r * 0.6, h * 0.2, cz=h * 0.8)]
    return (2 * r, 2 * r, h), {"radius": r}, parts


def _trash_bin(rng):
    r, h = rng.uniform(0.13, 0.22), rng.uniform(0.3, 0.6)
    return (2 * r, 2 * r, h), {"radius": r}, [_cyl(r, h)]


def _tv_stand(rng):
    w, d, h = rng.uniform(1.0, 1.8), rng.uniform(0.35, 0.5), rng.uniform(0.4, 0.6)
    return (w, d, h), {}, [_box(w, d, h), _box(w * 0.6, 0.06, w * 0.35, cz=h)]


# ---- street classes (kitti kind) ----
def _car(rng):
    l, w, h = rng.uniform(3.8, 4.8), rng.uniform(1.6, 1.9), rng.uniform(1.35, 1.7)
    parts = [_box(l, w, h * 0.5, cz=0.3), _box(l * rng.uniform(0.45, 0.6), w * 0.9, h * 0.45, cx=-l * 0.05, cz=0.3 + h * 0.5)]
    parts += [_box(0.6, 0.2, 0.6, cx=sx * l * 0.32, cy=sy * w / 2) for sx in (-1, 1) for sy in (-1, 1)]
    return (l, w, h + 0.3), {"roof": float(h)}, parts


def _pole(rng):
    h = rng.uniform(4.0, 8.0)
    return (0.2, 0.2, h), {}, [_cyl(0.1, h, sections=10)]


def _sign(rng):
    h, s = rng.uniform(2.0, 2.8), rng.uniform(0.5, 0.9)
    parts = [_cyl(0.04, h, sections=8), _box(0.06, s, s, cz=h)]
    return (0.1, s, h + s), {"plate": s}, parts


def _tree(rng):
    trunk, crown = rng.uniform(1.5, 3.0), rng.uniform(1.0, 2.2)
    parts = [_cyl(0.18, trunk, sections=10), _sphere(crown, cz=trunk + crown * 0.8)]
    return (2 * crown, 2 * crown, trunk + 1.8 * crown), {"crown": crown}, parts


def _street_bin(rng):
    return _trash_bin(rng)


def _building(rng):
    w, d, h = rng.uniform(8, 16), rng.uniform(6, 10), rng.uniform(6, 15)
    return (w, d, h), {"floors": int(h // 3)}, [_box(w, d, h)]


def _bench(rng):
    w = rng.uniform(1.4, 2.0)
    parts = [_box(w, 0.45, 0.05, cz=0.42), _box(w, 0.05, 0.4, cy=-0.2, cz=0.47)] + _legs(w, 0.45, 0.42, 0.06)
    return (w, 0.45, 0.87), {}, parts


INDOOR_CLASSES = {
    "table": (_table, ("wood", "glass", "metal"), ("brown", "white", "black", "beige", "grey")),
    "desk": (_desk, ("wood", "metal"), ("brown", "white", "black", "grey")),
    "chair": (_chair, ("wood", "plastic", "metal"), ("brown", "black", "white", "red", "blue")),
    "armchair": (_armchair, ("fabric", "leather"), ("blue", "green", "grey", "brown", "red")),
    "sofa": (_sofa, ("fabric", "leather"), ("grey", "blue", "beige", "brown", "green")),
    "bookshelf": (_shelf, ("wood", "metal"), ("brown", "white", "black")),
    "cabinet": (_cabinet, ("wood", "metal", "plastic"), ("white", "brown", "grey")),
    "bed": (_bed, ("fabric", "wood"), ("white", "blue", "beige", "grey")),
    "floor lamp": (_lamp, ("metal", "fabric"), ("white", "black", "yellow", "beige")),
    "potted plant": (_plant, ("ceramic", "plastic"), ("green",)),
    "monitor": (_monitor, ("plastic",), ("black", "grey", "white")),
    "stool": (_stool, ("wood", "metal"), ("brown", "black", "red")),
    "vase": (_vase, ("ceramic", "glass"), ("blue", "white", "teal", "orange")),
    "trash bin": (_trash_bin, ("metal", "plastic"), ("grey", "black", "green")),
    "tv stand": (_tv_stand, ("wood",), ("brown", "black", "white")),
}

STREET_CLASSES = {
    "car": (_car, ("metal",), ("red", "blue", "white", "black", "grey", "yellow")),
    "pole": (_pole, ("metal", "wood"), ("grey", "brown")),
    "traffic sign": (_sign, ("metal",), ("red", "blue", "yellow")),
    "tree": (_tree, ("wood",), ("green",)),
    "trash bin": (_street_bin, ("plastic", "metal"), ("green", "grey", "orange")),
    "building": (_building, ("stone",), ("beige", "grey", "white", "brown", "red")),
    "bench": (_bench, ("wood", "metal"), ("brown", "green", "grey")),
}


@dataclass(frozen=True)
class Look:
    """What a group of look-alike objects shares: class, colour, material, surface pattern, the shape
    (a builder seed) and a base appearance latent. Members differ only by a small instance part."""

    cls: str
    colour: str
    material: str
    pattern: str
    pattern_freq: float
    shape_seed: int
    latent: tuple[float, ...]


def draw_look(cls: str, rng: np.random.Generator, catalogue: dict) -> Look:
    _, materials, colours = catalogue[cls]
    return Look(cls, str(colours[rng.integers(len(colours))]), str(materials[rng.integers(len(materials))]),
                str(PATTERNS[rng.integers(len(PATTERNS))]), float(rng.uniform(4.0, 14.0)), int(rng.integers(1 << 31)),
                tuple(float(v) for v in rng.standard_normal(LATENT_DIM)))


def textured(look: Look, rng: np.random.Generator) -> Look:
    """A group's look never plain: a texture is what lets look-alikes differ visibly (its frequency does)."""
    if look.pattern != "plain":
        return look
    return Look(look.cls, look.colour, look.material, str(PATTERNS[1 + int(rng.integers(len(PATTERNS) - 1))]),
                look.pattern_freq, look.shape_seed, look.latent)


# How much look-alikes differ: size (fraction), appearance latent (fraction of a fresh draw), RGB tint (levels),
# texture frequency (fraction). Small but visible, like wear and small differences between identical desks.
GROUP_SPREAD = {"scale": 0.04, "latent": 0.35, "tint": 12.0, "freq": 0.12}


def make_object(obj_id: int, look: Look, rng: np.random.Generator, position: np.ndarray, yaw: float, catalogue: dict,
                group: int = 0) -> SceneObject:
    """Build one object of `look` placed at `position` (3,) with `yaw`. `group` > 0: a member of a look-alike
    group (shape and appearance within GROUP_SPREAD of the look); 0: a singleton with its own random shape."""
    import trimesh
    builder = catalogue[look.cls][0]
    if group:
        size, shape, parts = builder(np.random.default_rng(look.shape_seed))
        k = float(1.0 + rng.normal(0.0, GROUP_SPREAD["scale"]))
        latent = tuple(float(v) for v in np.asarray(look.latent) + GROUP_SPREAD["latent"] * rng.standard_normal(LATENT_DIM))
        tint, freq = GROUP_SPREAD["tint"], look.pattern_freq * float(1 + rng.normal(0, GROUP_SPREAD["freq"]))
    else:
        size, shape, parts = builder(rng)
        k, latent, tint, freq = 1.0, look.latent, 10.0, look.pattern_freq
    base = np.array(COLOURS[look.colour], dtype=np.float64)
    rgb = tuple(int(v) for v in np.clip(base + rng.normal(0, tint, 3), 0, 255))
    mesh = trimesh.util.concatenate(parts)
    pose = make_pose(rot_z(yaw), np.asarray(position, dtype=np.float64))
    pose[:3, :3] *= k
    mesh.apply_transform(pose)
    return SceneObject(
        id=obj_id, cls=look.cls, colour=look.colour, rgb=rgb, material=look.material,
        size=tuple(float(x) * k for x in size),
        shape={key: (float(v) if isinstance(v, (float, np.floating)) else v) for key, v in shape.items()},
        pattern=look.pattern, pattern_freq=float(freq), latent=latent,
        position=tuple(float(p) for p in position), yaw=float(yaw), mesh=mesh, group=group,
    )

