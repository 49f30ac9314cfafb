"""Procedural shape families, one per class: the embedded default asset library.

Each family turns a seeded parameter draw into a plausible instance, so
``model_id`` alone (``bottle_0042``) fixes the geometry and colours. Sizes are
in metres near the real object; the composer rescales to the protocol size.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import trimesh

from ..manifest import KNOWN_CLASSES, ROOM_CLASSES
from . import furniture
from . import texture as tex
from .base import Asset, AssetCache, Part, normalise_origin, pick_split, split_ids
from .shapes import _SECTIONS, _box, _color, _grey, _lathe

SOURCE = "procedural"

#: Instances per class: the counts of ShapeNet models the paper used; for the room protocol's own classes
#: its manifest's counts (the room itself is "background"); cap and table, shared, keep the table-top's.
INSTANCE_COUNTS = {"bottle": 110, "can": 25, "cap": 23, "keyboard": 36, "monitor": 95, "mug": 65, "table": 508,
                   "background": 200, "bowl": 186, "cereal_box": 40, "coffee_mug": 214, "coffee_table": 100,
                   "office_chair": 100, "soda_can": 108, "sofa": 100}
#: The order that seeds each family's draws (never the manifest's ids, which differ between protocols).
SEED_ORDER = KNOWN_CLASSES + tuple(c for c in ROOM_CLASSES if c not in KNOWN_CLASSES)


def bottle(rng: np.random.Generator) -> list[Part]:
    r = rng.uniform(0.025, 0.045)
    body = rng.uniform(0.10, 0.17)
    shoulder = rng.uniform(0.02, 0.05)
    neck_r = rng.uniform(0.25, 0.45) * r
    neck = rng.uniform(0.015, 0.04)
    cap_r = neck_r * rng.uniform(1.05, 1.2)
    cap_h = rng.uniform(0.012, 0.025)
    z1, z2 = body, body + shoulder
    z3 = z2 + neck
    glass = _lathe([(0, 0), (r * 0.95, 0), (r, 0.005), (r, z1 * 0.2), (r, z1 * 0.8), (r, z1), (neck_r, z2),
                    (neck_r, z3), (0, z3)])
    cap = _lathe([(0, z3 - 0.002), (cap_r, z3 - 0.002), (cap_r, z3 + cap_h), (0, z3 + cap_h)])
    body = Part(glass, _color(rng), 0.0, rng.uniform(0.05, 0.4))
    if rng.uniform() < 0.8:  # a paper label around the body
        lo, hi = sorted(rng.uniform(0.15, 0.85, size=2))
        hi = max(hi, lo + 0.25)
        body.texture = tex.label(rng, band=(lo * z1 / z3, min(hi, 0.95) * z1 / z3),
                                 body=np.array(body.color[:3]) * 255)
        body.uv = tex.cylindrical_uv(glass, (0.0, z3))
        body.color = (1.0, 1.0, 1.0, 1.0)
    return [body, Part(cap, _color(rng), 0.0, 0.5)]


def can(rng: np.random.Generator) -> list[Part]:
    r = rng.uniform(0.028, 0.045)
    h = rng.uniform(0.09, 0.16)
    rim = 0.004
    shell = _lathe([(0, 0.002), (r - rim, 0), (r, rim), (r, h * 0.1), (r, h * 0.9), (r, h - rim), (r - rim, h),
                    (r - 2 * rim, h - 0.002), (0, h - 0.002)])
    can = Part(shell, (1.0, 1.0, 1.0, 1.0), rng.uniform(0.3, 0.9), rng.uniform(0.2, 0.5))
    metal = np.full(3, rng.uniform(150, 230))
    can.texture = tex.label(rng, band=(0.08, 0.92), body=metal) if rng.uniform() < 0.6 else \
        tex.stripes(rng, vertical=bool(rng.integers(2)))
    can.uv = tex.cylindrical_uv(shell)
    return [can]


def mug(rng: np.random.Generator) -> list[Part]:
    r = rng.uniform(0.035, 0.05)
    h = rng.uniform(0.08, 0.12)
    t = rng.uniform(0.004, 0.007)
    body = _lathe([(0, 0), (r, 0), (r, h), (r - t, h), (r - t, t * 1.5), (0, t * 1.5)])
    major = rng.uniform(0.3, 0.4) * h
    minor = rng.uniform(0.006, 0.01)
    handle = trimesh.creation.torus(major, minor, major_sections=24, minor_sections=12)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([r + major * 0.4, 0, h * rng.uniform(0.45, 0.55)])
    color = _color(rng)
    cup = Part(body, color, 0.0, rng.uniform(0.2, 0.6))
    if rng.uniform() < 0.4:  # printed stripes or a pattern
        cup.texture = tex.stripes(rng) if rng.uniform() < 0.5 else tex.noise(rng, grain=(4, 12), strength=0.5)
        cup.uv = tex.cylindrical_uv(body)
        cup.color = (1.0, 1.0, 1.0, 1.0)
    return [cup, Part(handle, color, 0.0, 0.5)]


def cap(rng: np.random.Generator) -> list[Part]:
    r = rng.uniform(0.085, 0.1)
    h = rng.uniform(0.07, 0.1)
    angles = np.linspace(0, np.pi / 2, 12)
    dome = _lathe([(0, 0)] + [(r * np.cos(a), h * np.sin(a)) for a in angles])
    dome.apply_scale([1.0, rng.uniform(0.85, 0.95), 1.0])
    visor_len = rng.uniform(0.06, 0.09)
    visor = trimesh.creation.cylinder(radius=r * 0.85, height=0.006, sections=_SECTIONS)
    visor.apply_scale([visor_len / (r * 0.85), 1.0, 1.0])
    visor.apply_translation([r * 0.65, 0, 0.005])
    button = trimesh.creation.icosphere(subdivisions=1, radius=0.008)
    button.apply_translation([0, 0, h])
    color = _color(rng)
    crown = Part(dome, color, 0.0, 0.9)
    if rng.uniform() < 0.5:  # panels in two colours, or a fabric-like weave
        crown.texture = tex.stripes(rng, vertical=True) if rng.uniform() < 0.5 else tex.noise(rng, grain=(16, 16))
        crown.uv = tex.cylindrical_uv(dome)
        crown.color = (1.0, 1.0, 1.0, 1.0)
    return [crown, Part(visor, _color(rng) if rng.uniform() < 0.3 else color, 0.0, 0.9),
            Part(button, color, 0.0, 0.9)]


def keyboard(rng: np.random.Generator) -> list[Part]:
    length = rng.uniform(0.38, 0.46)
    depth = rng.uniform(0.12, 0.17)
    thick = rng.uniform(0.015, 0.025)
    slab = _box([length, depth, thick], [0, 0, thick / 2])
    rows = int(rng.integers(4, 7))
    cols = int(rng.integers(12, 19))
    pitch_x = (length * 0.94) / cols
    pitch_y = (depth * 0.85) / rows
    key_h = rng.uniform(0.004, 0.009)
    keys = []
    for i in range(rows):
        for j in range(cols):
            cx = -length * 0.47 + (j + 0.5) * pitch_x
            cy = -depth * 0.425 + (i + 0.5) * pitch_y
            keys.append(_box([pitch_x * 0.82, pitch_y * 0.8, key_h], [cx, cy, thick + key_h / 2]))
    body_color = _grey(rng) if rng.uniform() < 0.7 else _color(rng)
    key_color = _grey(rng, 0.05, 0.9)
    return [Part(slab, body_color, 0.0, 0.6), Part(trimesh.util.concatenate(keys), key_color, 0.0, 0.5)]


def monitor(rng: np.random.Generator) -> list[Part]:
    width = rng.uniform(0.4, 0.6)
    aspect = rng.uniform(0.55, 0.75)
    height = width * aspect
    thick = rng.uniform(0.015, 0.04)
    lift = rng.uniform(0.05, 0.12)
    base_w, base_d = width * rng.uniform(0.35, 0.55), rng.uniform(0.12, 0.2)
    base = _box([base_w, base_d, 0.012], [0, 0, 0.006])
    neck = _box([0.04, 0.025, lift + height / 2], [0, thick / 2 + 0.0125, (lift + height / 2) / 2 + 0.012])
    panel = _box([width, thick, height], [0, 0, lift + height / 2])
    bezel = rng.uniform(0.008, 0.02)
    screen = _box([width - 2 * bezel, 0.002, height - 2 * bezel], [0, -thick / 2 - 0.001, lift + height / 2])
    frame_color = _grey(rng, 0.02, 0.6)
    screen_color = _grey(rng, 0.0, 0.08) if rng.uniform() < 0.6 else _color(rng, val=(0.2, 0.7))
    return [Part(base, frame_color, 0.3, 0.5), Part(neck, frame_color, 0.3, 0.5), Part(panel, frame_color, 0.1, 0.5),
            Part(screen, screen_color, 0.0, 0.1)]


def table(rng: np.random.Generator) -> list[Part]:
    length = 1.0
    width = rng.uniform(0.65, 0.9)
    height = rng.uniform(0.68, 0.78)
    top_t = rng.uniform(0.025, 0.05)
    top = _box([length, width, top_t], [0, 0, height - top_t / 2])
    leg_h = height - top_t
    wood = _color(rng, sat=(0.2, 0.7), val=(0.25, 0.85))
    surface = Part(top, wood, 0.0, rng.uniform(0.4, 0.8))
    if rng.uniform() < 0.7:  # wood grain (noise stretched along the length) or a plain laminate
        surface.texture = tex.noise(rng, size=(128, 256), grain=(24, 3), base=np.array(wood[:3]) * 255)
        surface.uv = tex.planar_uv(top)
        surface.color = (1.0, 1.0, 1.0, 1.0)
    parts = [surface]
    if rng.uniform() < 0.75:  # four legs
        leg = rng.uniform(0.035, 0.07)
        inset = rng.uniform(0.03, 0.08)
        legs = [_box([leg, leg, leg_h], [sx * (length / 2 - inset - leg / 2), sy * (width / 2 - inset - leg / 2), leg_h / 2])
                for sx in (-1, 1) for sy in (-1, 1)]
        parts.append(Part(trimesh.util.concatenate(legs), _color(rng, val=(0.1, 0.7)), rng.uniform(0, 0.8), 0.5))
    else:  # pedestal: a column on a foot
        col = trimesh.creation.cylinder(radius=rng.uniform(0.04, 0.08), height=leg_h, sections=_SECTIONS)
        col.apply_translation([0, 0, leg_h / 2])
        foot = trimesh.creation.cylinder(radius=width * rng.uniform(0.3, 0.45), height=0.03, sections=_SECTIONS)
        foot.apply_translation([0, 0, 0.015])
        parts.append(Part(trimesh.util.concatenate([col, foot]), _color(rng, val=(0.1, 0.7)), rng.uniform(0, 0.8), 0.5))
    return parts


FAMILIES: dict[str, Callable[[np.random.Generator], list[Part]]] = {
    "bottle": bottle, "can": can, "cap": cap, "keyboard": keyboard, "monitor": monitor, "mug": mug, "table": table,
    # the room protocol: its mugs and cans are the table-top families; a coffee table is a low table
    "coffee_mug": mug, "soda_can": can, "background": furniture.room, "bowl": furniture.bowl,
    "cereal_box": furniture.cereal_box, "coffee_table": furniture.coffee_table,
    "office_chair": furniture.office_chair, "sofa": furniture.sofa,
}


class ProceduralLibrary:
    """Asset library of procedural instances; ids ``<class>_<index>``: of the class's count the first half
    train, the rest test; val instances are made past the count (as many as test), so asking for a val split
    leaves the train and test pools as they were."""

    source = SOURCE

    def __init__(self, counts: dict[str, int] | None = None):
        self.counts = dict(INSTANCE_COUNTS if counts is None else counts)
        self._cache = AssetCache()

    def model_ids(self, class_name: str, split: str) -> list[str]:
        n = self.counts[class_name]
        train, test, _ = split_ids([f"{class_name}_{i:04d}" for i in range(n)])
        val = [f"{class_name}_{i:04d}" for i in range(n, n + len(test))]
        return pick_split(train, test, val, split)

    def load(self, class_name: str, model_id: str) -> Asset:
        prefix, _, index = model_id.rpartition("_")
        if prefix != class_name or class_name not in FAMILIES or not index.isdigit():
            raise KeyError(f"no procedural model {model_id!r} for class {class_name!r}")

        def make() -> Asset:
            rng = np.random.default_rng([SEED_ORDER.index(class_name), int(index)])  # not the manifest id
            return Asset(class_name, model_id, SOURCE, normalise_origin(FAMILIES[class_name](rng)))

        return self._cache.get(model_id, make)
