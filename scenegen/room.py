"""Scene composition of the room protocol (``--protocol rgbd-scenes``): a synthetic twin of RGB-D Scenes v2.

A room (floor, walls, ceiling; class background, instance 0) holds a sofa with a coffee table before it and
a table with office chairs around it, all inside the loop a person walks; table-top objects of the v2
classes stand on both tables; point lights hang under the ceiling. The camera is handheld
(``camera.walk_poses``). Everything is drawn from the scene's own generator, as in ``compose``.
"""
from __future__ import annotations

import numpy as np

from .assets import Asset, AssetLibrary
from .assets.furniture import WALL
from .camera import loop_points, walk_poses
from .classes import ROOM_OBJECTS
from .compose import (PlacedObject, PlacementError, PointLightSpec, SceneSpec, choose, footprint, place_objects,
                      rectangles_overlap, scale_to_size, scene_rng)
from .config import GeneratorConfig, RoomConfig
from .geometry import make_pose, rotation_z

PROTOCOL = "rgbd-scenes"
_TABLE_HEIGHT = 0.75  # where the lights' irradiance is set, metres above the floor


def room_interior(room: Asset) -> tuple[np.ndarray, float, float]:
    """(half sizes (2,) of the floor inside the walls, the floor's top z, the ceiling's underside z) in the
    room asset's own frame."""
    b = room.bounds
    floor_top = float(room.parts[0].mesh.bounds[1, 2])
    ceiling = float(room.parts[2].mesh.bounds[0, 2])
    return (b[1, :2] - b[0, :2]) / 2 - WALL, floor_top, ceiling


def _quad(asset: Asset, scale: float, xy: np.ndarray, yaw: float, grow: float = 0.0) -> np.ndarray:
    """(4, 2) floor footprint of an asset placed at ``xy`` turned by ``yaw``, grown by ``grow`` each side."""
    b = asset.bounds * scale
    half = (b[1, :2] - b[0, :2]) / 2 + grow
    centre = xy + rotation_z(yaw)[:2, :2] @ ((b[1, :2] + b[0, :2]) / 2)
    return footprint(*half, centre, yaw)


def _scale(asset: Asset) -> float:
    """The asset's own factor to its class's size (each chair its own: models differ in their extent)."""
    return scale_to_size(asset, PROTOCOL)


def _half(asset: Asset, scale: float) -> np.ndarray:
    b = asset.bounds * scale
    return (b[1, :2] - b[0, :2]) / 2


def _inside(quad: np.ndarray, half: np.ndarray) -> bool:
    """Whether a quad's corners (4, 2) lie inside the rounded rectangle |x/a|^4 + |y/b|^4 <= 1 of half sizes
    ``half`` (the walk's loop is one, pulled in by its clearance)."""
    return bool((((np.abs(quad) / half) ** 4).sum(axis=1) <= 1.0).all())


def layout_furniture(sofa: Asset, coffee: Asset, table: Asset, chairs: list[Asset], region: np.ndarray,
                     cfg: RoomConfig, rng: np.random.Generator, tries: int = 50):
    """Poses (x, y, yaw) for sofa, coffee table, table and chairs (in that order) and their footprints, all
    inside the rounded rectangle of ``region`` (2,) half sizes about the room centre (``_inside``) and ``furniture_margin`` apart; None when this
    attempt fails. The coffee table stands ``coffee_table_gap`` before the sofa's front (+Y); the table, with
    each chair at a side of it facing it, is tried ``tries`` times around them."""
    m = cfg.furniture_margin

    def somewhere(half: np.ndarray, yaw: float) -> np.ndarray:  # a centre whose turned box fits the region
        room = np.maximum(region - np.abs(rotation_z(yaw)[:2, :2]) @ half, 0.0)
        return rng.uniform(-room, room)

    def fits(group: list, others: list) -> bool:
        quads = [_quad(a, sc, xy, w) for xy, w, a, sc in group]
        if not all(_inside(q, region) for q in quads):
            return False
        grown = [_quad(a, sc, xy, w, m / 2) for xy, w, a, sc in group]
        return not any(rectangles_overlap(g, o) for g in grown for o in others)

    yaw = np.radians(90.0 * int(rng.integers(4)) + rng.uniform(-10, 10))
    sofa_xy = somewhere(_half(sofa, _scale(sofa)), yaw)
    ahead = rotation_z(yaw)[:2, :2] @ np.array([0.0, 1.0])
    gap = _half(sofa, _scale(sofa))[1] + cfg.coffee_table_gap + _half(coffee, _scale(coffee))[1]
    lounge = [(sofa_xy, yaw, sofa, _scale(sofa)),
              (sofa_xy + gap * ahead + rng.uniform(-0.1, 0.1, 2), yaw, coffee, _scale(coffee))]
    if not fits(lounge, []):
        return None
    taken = [_quad(a, sc, xy, w, m / 2) for xy, w, a, sc in lounge]
    t_half = _half(table, _scale(table))
    c_depth = max((2 * _half(c, _scale(c))[1] for c in chairs), default=0.0)  # room for the deepest chair
    for _ in range(tries):
        t_yaw = rng.uniform(0, 2 * np.pi)
        t_xy = somewhere(t_half + c_depth, t_yaw)
        desk = [(t_xy, t_yaw, table, _scale(table))]
        for chair, side in zip(chairs, rng.permutation(4)):
            normal = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]][side], dtype=np.float64)
            reach = t_half @ np.abs(normal) + _half(chair, _scale(chair))[1] + 0.05  # clear of the top
            local = normal * reach + np.array([normal[1], normal[0]]) * rng.uniform(-0.15, 0.15)
            towards = -rotation_z(t_yaw)[:2, :2] @ normal
            facing = np.arctan2(-towards[0], towards[1])  # the yaw that turns the chair's +Y towards the table
            desk.append((t_xy + rotation_z(t_yaw)[:2, :2] @ local, facing, chair, _scale(chair)))
        chairs_apart = all(not rectangles_overlap(_quad(a, sc, xy, w, m / 2), _quad(b, sb, xb, wb, m / 2))
                           for i, (xy, w, a, sc) in enumerate(desk[1:]) for xb, wb, b, sb in desk[2 + i:])
        if chairs_apart and fits(desk, taken):
            placed = lounge + desk
            return [(xy, w) for xy, w, _, _ in placed], [_quad(a, sc, xy, w) for xy, w, a, sc in placed]
    return None


def _clear_of(points: np.ndarray, quads: list[np.ndarray], clearance: float) -> bool:
    """Whether every point (N, 2) keeps ``clearance`` from every convex quad (4, 2)."""
    for q in quads:
        edges = np.roll(q, -1, axis=0) - q
        rel = points[:, None, :] - q[None]  # (N, 4, 2)
        t = np.clip((rel * edges).sum(-1) / (edges ** 2).sum(-1), 0, 1)
        dist = np.linalg.norm(rel - t[..., None] * edges, axis=-1).min(axis=1)
        cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
        inside = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
        if (inside | (dist < clearance)).any():
            return False
    return True


def walk_loop(quads: list[np.ndarray], path_half: np.ndarray, walk, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) the loop a person walks: close around the furniture (its footprints' bounding box, the walk's
    clearance beyond its corners even where the wobble pulls in), within ``path_half`` of the room centre
    (the walls' clearance), so the camera stays about a metre from what it films, as on RGB-D Scenes."""
    pts = np.concatenate(quads)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    # the rounded rectangle passes its diagonal at 2^(-1/4) of its half sizes: grow it so the box's corners
    # keep the clearance there after the wobble's pull
    half = np.minimum(((hi - lo) / 2 + walk.furniture_clearance) * 2 ** 0.25 / (1 - walk.wobble), path_half)
    centre = np.clip((lo + hi) / 2, -(path_half - half), path_half - half)
    return loop_points(half, centre, walk.wobble, rng.uniform(0, 2 * np.pi))


def _lights(cfg: RoomConfig, interior: np.ndarray, ceiling: float, intensity_scale: float,
            rng: np.random.Generator) -> list[PointLightSpec]:
    out = []
    for _ in range(int(rng.integers(cfg.light_count_min, cfg.light_count_max + 1))):
        pos = np.append(rng.uniform(-interior / 2, interior / 2), ceiling - 0.15)  # away from the walls
        d = ceiling - 0.15 - _TABLE_HEIGHT
        out.append(PointLightSpec(pos, cfg.light_energy, cfg.light_energy * d ** 2 * intensity_scale))
    return out


def compose_room(config: GeneratorConfig, index: int, library: AssetLibrary) -> SceneSpec:
    """The complete, deterministic description of room ``index`` of a dataset."""
    rng = scene_rng(config.seed, index)
    cfg, walk = config.room, config.room.walk
    split = config.split_of(index)

    def pick(cls: str) -> Asset:
        return library.load(cls, choose(library.model_ids(cls, split), rng))

    room = pick("background")
    interior, floor_top, ceiling = room_interior(room)
    sofa, coffee, table = pick("sofa"), pick("coffee_table"), pick("table")
    chairs = [pick("office_chair") for _ in range(int(rng.integers(cfg.chairs_min, cfg.chairs_max + 1)))]
    path_half = interior - walk.wall_clearance
    # the loop pulled in by its wobble and the clearance (close to the offset curve; checked point by point below)
    region = path_half * (1 - walk.wobble) - walk.furniture_clearance
    if (region <= 0).any():
        raise PlacementError(f"a {np.round(2 * interior, 2).tolist()} m room leaves no floor inside the walk")
    for attempt in range(cfg.layout_attempts):
        if attempt == cfg.layout_attempts // 2 and len(chairs) > cfg.chairs_min:
            chairs = chairs[:cfg.chairs_min]  # a small room: fewer chairs
        layout = layout_furniture(sofa, coffee, table, chairs, region, cfg, rng)
        if layout is None:
            continue
        poses, quads = layout
        loop = walk_loop(quads, path_half, walk, rng)
        if _clear_of(loop, quads, walk.furniture_clearance):
            break
    else:
        raise PlacementError(f"could not lay out a sofa, coffee table, table and {len(chairs)} chairs in a "
                             f"{np.round(2 * interior, 2).tolist()} m room ({cfg.layout_attempts} attempts)")
    room_pose = make_pose(np.eye(3), [0.0, 0.0, -floor_top])  # the floor's top at z = 0
    objects = [PlacedObject(0, room, 1.0, room_pose, PROTOCOL)]
    furniture = [sofa, coffee, table] + chairs
    for k, ((xy, yaw), asset) in enumerate(zip(poses, furniture)):
        objects.append(PlacedObject(1 + k, asset, _scale(asset), make_pose(rotation_z(yaw), [*xy, 0.0]),
                                    PROTOCOL))
    tops = []
    for holder in objects[2:4]:  # the coffee table and the table: objects in its frame, then to the world
        b = holder.asset.bounds * holder.scale
        n = int(rng.integers(cfg.objects_min, cfg.objects_max + 1))
        assets = [pick(ROOM_OBJECTS[int(i)]) for i in rng.integers(len(ROOM_OBJECTS), size=n)]
        for o in place_objects(assets, b[:, :2], float(b[1, 2]), config.placement, rng, len(objects), PROTOCOL):
            o.pose = holder.pose @ o.pose  # from the table's frame to the world
            objects.append(o)
        tops.append(holder.pose[:3, 3] + [0.0, 0.0, b[1, 2]])
    targets = np.stack(tops)
    lights = _lights(cfg, interior, ceiling - floor_top, config.lights.intensity_scale, rng)
    ambient = float(rng.uniform(0.25, 0.55))
    poses = walk_poses(walk, config.frames, loop, 0.0, targets, rng)
    return SceneSpec(index, split, objects, lights, ambient, (0.0, 0.0, 0.0), poses, targets.mean(axis=0))
