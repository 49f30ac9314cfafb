"""Procedural families of the room protocol: the room itself, furniture, and the small objects of RGB-D
Scenes v2 that the table-top families lack (bowl, cereal box).

Conventions as in ``procedural``: metres near the real object, Z up; furniture you sit on faces +Y (its back
at -Y), so the composer can turn a sofa towards its coffee table and a chair towards its table.
"""
from __future__ import annotations

import numpy as np
import trimesh

from . import texture as tex
from .base import Part
from .shapes import _SECTIONS, _box, _color, _grey, _lathe

WALL = 0.1  # thickness of the room's walls, floor and ceiling, metres


def _fabric(rng: np.random.Generator, part: Part, axes=(0, 1)) -> Part:
    """A woven-looking colour (noise at two scales) mapped flat onto the part."""
    part.texture = tex.noise(rng, grain=(24, 24), strength=0.25, base=np.array(part.color[:3]) * 255)
    part.uv = tex.planar_uv(part.mesh, axes)
    part.color = (1.0, 1.0, 1.0, 1.0)
    return part


def room(rng: np.random.Generator) -> list[Part]:
    """Floor, four walls and a ceiling (parts in that order), the inside faces visible: W x D (x, y)
    6.5-8.5 m, 2.5-3 m high. The floor's top is the room's z = 0 once the composer puts it there."""
    w, d, h = rng.uniform(6.5, 8.5), rng.uniform(6.5, 8.5), rng.uniform(2.5, 3.0)
    t = WALL
    floor = _box([w + 2 * t, d + 2 * t, t], [0, 0, -t / 2])
    walls = trimesh.util.concatenate([
        _box([t, d + 2 * t, h], [sx * (w + t) / 2, 0, h / 2]) for sx in (-1, 1)] + [
        _box([w, t, h], [0, sy * (d + t) / 2, h / 2]) for sy in (-1, 1)])
    ceiling = _box([w + 2 * t, d + 2 * t, t], [0, 0, h + t / 2])
    wood = _color(rng, sat=(0.2, 0.6), val=(0.3, 0.8))
    ground = Part(floor, wood, 0.0, rng.uniform(0.5, 0.9))
    if rng.uniform() < 0.6:  # boards (grain stretched along x) or a carpet
        ground.texture = tex.noise(rng, size=(256, 256), grain=(48, 4), base=np.array(wood[:3]) * 255)
    else:
        ground.texture = tex.noise(rng, size=(256, 256), grain=(64, 64), strength=0.2, base=np.array(wood[:3]) * 255)
    ground.uv, ground.color = tex.planar_uv(floor), (1.0, 1.0, 1.0, 1.0)
    paint = _color(rng, sat=(0.0, 0.25), val=(0.6, 0.95))
    wall = Part(walls, paint, 0.0, 0.9)
    wall.texture = tex.noise(rng, size=(128, 256), grain=(6, 24), strength=0.08, base=np.array(paint[:3]) * 255)
    wall.uv, wall.color = tex.cylindrical_uv(walls), (1.0, 1.0, 1.0, 1.0)  # around the room, up the wall
    return [ground, wall, Part(ceiling, _grey(rng, 0.7, 0.95), 0.0, 0.9)]


def sofa(rng: np.random.Generator) -> list[Part]:
    length, depth = rng.uniform(1.7, 2.2), rng.uniform(0.8, 0.95)
    seat, back, arm = rng.uniform(0.38, 0.45), rng.uniform(0.75, 0.9), rng.uniform(0.55, 0.65)
    arm_w, back_t, foot = rng.uniform(0.12, 0.2), rng.uniform(0.15, 0.25), rng.uniform(0.04, 0.1)
    cushion = rng.uniform(0.1, 0.15)
    base = _box([length, depth, seat - cushion - foot], [0, 0, foot + (seat - cushion - foot) / 2])
    backrest = _box([length, back_t, back - foot], [0, -depth / 2 + back_t / 2, foot + (back - foot) / 2])
    arms = trimesh.util.concatenate([_box([arm_w, depth, arm - foot], [sx * (length - arm_w) / 2, 0,
                                                                       foot + (arm - foot) / 2]) for sx in (-1, 1)])
    n = int(rng.integers(2, 4))
    inner = (length - 2 * arm_w) / n
    cushions = trimesh.util.concatenate([
        _box([inner * 0.97, depth - back_t, cushion], [-length / 2 + arm_w + (k + 0.5) * inner, back_t / 2,
                                                       seat - cushion / 2]) for k in range(n)])
    feet = trimesh.util.concatenate([_box([0.05, 0.05, foot], [sx * (length / 2 - 0.06), sy * (depth / 2 - 0.06),
                                                               foot / 2]) for sx in (-1, 1) for sy in (-1, 1)])
    cloth = _color(rng, sat=(0.1, 0.7), val=(0.15, 0.8))
    body = [Part(trimesh.util.concatenate([base, backrest, arms]), cloth, 0.0, 0.95),
            Part(cushions, cloth if rng.uniform() < 0.6 else _color(rng, sat=(0.1, 0.6)), 0.0, 0.95)]
    return [_fabric(rng, body[0], (0, 2)), _fabric(rng, body[1]), Part(feet, _grey(rng, 0.05, 0.4), 0.2, 0.5)]


def office_chair(rng: np.random.Generator) -> list[Part]:
    seat_h, seat_w = rng.uniform(0.44, 0.52), rng.uniform(0.44, 0.52)
    back_h, caster = rng.uniform(0.45, 0.6), 0.03
    seat = _box([seat_w, seat_w, 0.07], [0, 0, seat_h - 0.035])
    back = _box([seat_w * rng.uniform(0.85, 1.0), 0.05, back_h], [0, -seat_w / 2 + 0.03, seat_h + 0.08 + back_h / 2])
    post = _box([0.05, 0.04, 0.12], [0, -seat_w / 2 + 0.03, seat_h + 0.04])
    column = trimesh.creation.cylinder(radius=0.025, height=seat_h - 0.13, sections=16)
    column.apply_translation([0, 0, 0.1 + (seat_h - 0.13) / 2])
    spokes, wheels = [], []
    arm = rng.uniform(0.28, 0.34)
    for k in range(5):  # the five-star base, a caster under each arm's tip
        a = 2 * np.pi * k / 5 + np.pi / 2
        spoke = _box([arm, 0.05, 0.04], [arm / 2, 0, caster * 2 + 0.02])
        spoke.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 0, 1]))
        spokes.append(spoke)
        wheel = trimesh.creation.icosphere(subdivisions=1, radius=caster)
        wheel.apply_translation([arm * np.cos(a), arm * np.sin(a), caster])
        wheels.append(wheel)
    frame = _grey(rng, 0.02, 0.35)
    cover = _color(rng, sat=(0.0, 0.7), val=(0.05, 0.6))
    parts = [Part(trimesh.util.concatenate([seat, back]), cover, 0.0, 0.9),
             Part(trimesh.util.concatenate([post, column] + spokes), frame, rng.uniform(0.3, 0.9), 0.4),
             Part(trimesh.util.concatenate(wheels), _grey(rng, 0.02, 0.1), 0.0, 0.5)]
    if rng.uniform() < 0.6:  # armrests
        rests = [_box([0.05, seat_w * 0.6, 0.03], [sx * (seat_w / 2 + 0.02), 0, seat_h + 0.2]) for sx in (-1, 1)]
        rests += [_box([0.03, 0.04, 0.2], [sx * (seat_w / 2 + 0.02), 0, seat_h + 0.1]) for sx in (-1, 1)]
        parts.append(Part(trimesh.util.concatenate(rests), frame, 0.3, 0.5))
    return [_fabric(rng, parts[0], (0, 2))] + parts[1:]


def coffee_table(rng: np.random.Generator) -> list[Part]:
    length, width = rng.uniform(0.9, 1.2), rng.uniform(0.5, 0.75)
    height, top_t = rng.uniform(0.38, 0.48), rng.uniform(0.02, 0.05)
    top = _box([length, width, top_t], [0, 0, height - top_t / 2])
    wood = _color(rng, sat=(0.2, 0.7), val=(0.2, 0.85))
    surface = Part(top, wood, 0.0, rng.uniform(0.3, 0.8))
    if rng.uniform() < 0.7:
        surface.texture = tex.noise(rng, size=(128, 256), grain=(24, 3), base=np.array(wood[:3]) * 255)
        surface.uv, surface.color = tex.planar_uv(top), (1.0, 1.0, 1.0, 1.0)
    leg, inset = rng.uniform(0.04, 0.07), rng.uniform(0.02, 0.06)
    legs = [_box([leg, leg, height - top_t], [sx * (length / 2 - inset - leg / 2), sy * (width / 2 - inset - leg / 2),
                                              (height - top_t) / 2]) for sx in (-1, 1) for sy in (-1, 1)]
    if rng.uniform() < 0.5:  # a shelf between the legs
        legs.append(_box([length - 2 * inset, width - 2 * inset, 0.02], [0, 0, rng.uniform(0.08, 0.15)]))
    return [surface, Part(trimesh.util.concatenate(legs), wood if rng.uniform() < 0.5 else _color(rng), 0.0, 0.6)]


def bowl(rng: np.random.Generator) -> list[Part]:
    r, h, t = rng.uniform(0.06, 0.1), rng.uniform(0.045, 0.08), rng.uniform(0.004, 0.008)
    foot = r * rng.uniform(0.4, 0.6)
    k = np.linspace(0.0, 1.0, 8)
    outer = [(foot + (r - foot) * np.sin(a * np.pi / 2), h * a) for a in k]  # a rounded wall from the foot up
    inner = [(max(x - t, 0.0), max(z, t)) for x, z in reversed(outer)]
    body = _lathe([(0, 0)] + outer + inner + [(0, t)], sections=_SECTIONS)
    part = Part(body, _color(rng, sat=(0.0, 0.8), val=(0.4, 0.95)), 0.0, rng.uniform(0.1, 0.5))
    if rng.uniform() < 0.4:
        part.texture = tex.stripes(rng, vertical=False)
        part.uv, part.color = tex.cylindrical_uv(body), (1.0, 1.0, 1.0, 1.0)
    return [part]


def cereal_box(rng: np.random.Generator) -> list[Part]:
    w, d, h = rng.uniform(0.19, 0.28), rng.uniform(0.05, 0.08), rng.uniform(0.25, 0.33)
    box = _box([w, d, h], [0, 0, h / 2])
    part = Part(box, (1.0, 1.0, 1.0, 1.0), 0.0, 0.6)
    part.texture = tex.label(rng, band=(0.15, 0.85))  # the printed front and back
    part.uv = tex.planar_uv(box, (0, 2))
    return [part]
