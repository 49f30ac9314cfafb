"""Scene composition: a table, five objects resting on it, lights, and a camera orbit.

Everything is drawn from one generator seeded by (dataset seed, scene index),
so a scene is reproducible on its own, whichever worker renders it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .assets import Asset, AssetLibrary
from .camera import orbit_poses
from .classes import TABLETOP_CLASSES, class_spec
from .config import GeneratorConfig, LightConfig, PlacementConfig
from .errors import UserError
from .geometry import make_pose, rotation_z, spherical_to_cartesian


class PlacementError(UserError, RuntimeError):
    """The objects could not be placed on the table."""


@dataclass
class PlacedObject:
    instance_id: int
    asset: Asset
    scale: float  # uniform factor from the asset's units to metres
    pose: np.ndarray  # (4, 4) object to world; world point = pose @ (scale * vertex)
    protocol: str = "shapenet-scene"  # whose class numbering the object's class takes

    @property
    def class_name(self) -> str:
        return self.asset.class_name

    @property
    def class_id(self) -> int:
        return class_spec(self.asset.class_name, self.protocol).id


@dataclass
class PointLightSpec:
    position: np.ndarray  # (3,) world, metres
    energy: float  # the protocol's light strength
    intensity: float  # what pyrender is given (see LightConfig)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass
class SceneSpec:
    index: int
    split: str
    objects: list[PlacedObject]  # the table first (instance 1), then the table-top objects
    lights: list[PointLightSpec]
    ambient: float
    background: tuple[float, float, float]
    camera_poses: np.ndarray  # (frames, 4, 4) camera to world, OpenCV axes
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the table-top centre the camera looks at


def scene_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, index]))


def scene_name(index: int) -> str:
    return f"scene_{index:04d}"


def scale_to_size(asset: Asset, protocol: str = "shapenet-scene") -> float:
    extent = asset.bounds[1] - asset.bounds[0]
    return class_spec(asset.class_name, protocol).size / float(extent.max())


def footprint(half_x: float, half_y: float, centre: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 2) corners of a rectangle of half sizes (half_x, half_y) turned by ``yaw`` about ``centre`` (2,)."""
    corners = np.array([[-half_x, -half_y], [half_x, -half_y], [half_x, half_y], [-half_x, half_y]])
    c, s = np.cos(yaw), np.sin(yaw)
    return corners @ np.array([[c, s], [-s, c]]) + centre


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quads (4, 2); touching counts as overlap."""
    for quad in (a, b):
        for i in range(4):
            edge = quad[(i + 1) % 4] - quad[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def place_objects(assets: list[Asset], top_bounds: np.ndarray, top_z: float, cfg: PlacementConfig,
                  rng: np.random.Generator, first_instance: int = 2,
                  protocol: str = "shapenet-scene") -> list[PlacedObject]:
    """Rest ``assets`` on the table top with random yaw, uniform position and no footprint overlap.

    top_bounds: (2, 2) [[xmin, ymin], [xmax, ymax]] of the table top in world metres.
    Footprints are the objects' turned bounding rectangles grown by margin / 2,
    so neighbours keep ``margin`` apart; they also stay ``margin`` inside the edge.
    Objects are tried largest footprint first, each up to ``max_tries`` times;
    a layout that gets stuck is started again, up to ``layout_attempts`` times.
    Instance ids follow the order of ``assets``.
    """
    scales = [scale_to_size(a, protocol) for a in assets]
    areas = [float(np.prod((a.bounds[1, :2] - a.bounds[0, :2]) * s)) for a, s in zip(assets, scales)]
    order = sorted(range(len(assets)), key=lambda k: -areas[k])
    for _ in range(cfg.layout_attempts):
        poses: dict[int, np.ndarray] = {}
        quads: list[np.ndarray] = []
        for k in order:
            pose, quad = _place_one(assets[k], scales[k], quads, top_bounds, top_z, cfg, rng)
            if pose is None:
                break
            poses[k] = pose
            quads.append(quad)
        else:
            return [PlacedObject(first_instance + k, a, scales[k], poses[k], protocol) for k, a in enumerate(assets)]
    names = ", ".join(a.class_name for a in assets)
    size = np.round(top_bounds[1] - top_bounds[0], 3).tolist()
    raise PlacementError(f"could not fit {names} on a {size} m table top with margin {cfg.margin} m "
                         f"({cfg.layout_attempts} layouts of up to {cfg.max_tries} tries per object)")


def _place_one(asset: Asset, scale: float, quads: list[np.ndarray], top_bounds: np.ndarray, top_z: float,
               cfg: PlacementConfig, rng: np.random.Generator):
    """One object by rejection sampling: (pose, footprint quad), or (None, None) after max_tries."""
    b = asset.bounds * scale
    half = (b[1, :2] - b[0, :2]) / 2
    offset = (b[1, :2] + b[0, :2]) / 2  # bounding-box centre in the object frame
    lo, hi = top_bounds[0] + cfg.margin, top_bounds[1] - cfg.margin
    for _ in range(cfg.max_tries):
        yaw = rng.uniform(0.0, 2 * np.pi)
        xy = rng.uniform(top_bounds[0], top_bounds[1])
        centre = xy + rotation_z(yaw)[:2, :2] @ offset
        tight = footprint(*half, centre, yaw)
        if (tight < lo).any() or (tight > hi).any():
            continue
        quad = footprint(*(half + cfg.margin / 2), centre, yaw)
        if any(rectangles_overlap(quad, q) for q in quads):
            continue
        z = top_z - b[0, 2]  # lowest point on the top surface
        return make_pose(rotation_z(yaw), [xy[0], xy[1], z]), quad
    return None, None


def point_light(target: np.ndarray, distance: float, azimuth: float, elevation: float, energy: float,
                intensity_scale: float) -> PointLightSpec:
    """A light ``distance`` from ``target`` (angles in radians) whose irradiance there is
    ``energy * intensity_scale`` (pyrender's point lights fall off with the squared distance)."""
    pos = target + spherical_to_cartesian(distance, azimuth, elevation)
    return PointLightSpec(pos, energy, energy * distance**2 * intensity_scale)


def sample_lights(cfg: LightConfig, target: np.ndarray, rng: np.random.Generator) -> tuple[list[PointLightSpec], float]:
    """4-6 point lights around ``target`` and an ambient level, as in the protocol."""
    n = int(rng.integers(cfg.count_min, cfg.count_max + 1))
    lights = []
    for _ in range(n):
        dist = rng.uniform(cfg.distance_min, cfg.distance_max)
        az = np.radians(rng.uniform(0.0, 360.0))
        el = np.radians(rng.uniform(cfg.elevation_min, cfg.elevation_max))
        energy = max(float(rng.normal(cfg.energy_mean, cfg.energy_std)), 0.0)
        lights.append(point_light(target, dist, az, el, energy, cfg.intensity_scale))
    ambient = float(rng.uniform(cfg.ambient_min, cfg.ambient_max))
    return lights, ambient


def compose_scene(config: GeneratorConfig, index: int, library: AssetLibrary) -> SceneSpec:
    """The complete, deterministic description of scene ``index`` of a dataset (its protocol's kind of scene)."""
    if config.protocol == "rgbd-scenes":
        from .room import compose_room

        return compose_room(config, index, library)
    rng = scene_rng(config.seed, index)
    split = config.split_of(index)

    table_asset = library.load("table", choose(library.model_ids("table", split), rng))
    t_scale = scale_to_size(table_asset)
    tb = table_asset.bounds * t_scale
    table = PlacedObject(1, table_asset, t_scale, make_pose(np.eye(3), [-(tb[0, 0] + tb[1, 0]) / 2,
                                                                      -(tb[0, 1] + tb[1, 1]) / 2, -tb[0, 2]]))
    top_z = tb[1, 2] - tb[0, 2]
    half = (tb[1, :2] - tb[0, :2]) / 2
    top_bounds = np.stack([-half, half])

    n = config.placement.objects_per_scene
    if not 1 <= n <= len(TABLETOP_CLASSES):
        raise ValueError(f"objects_per_scene must be in 1..{len(TABLETOP_CLASSES)}, got {n}")
    classes = [TABLETOP_CLASSES[i] for i in rng.permutation(len(TABLETOP_CLASSES))[:n]]
    assets = [library.load(c, choose(library.model_ids(c, split), rng)) for c in classes]
    objects = place_objects(assets, top_bounds, top_z, config.placement, rng)

    target = np.array([0.0, 0.0, top_z])
    lights, ambient = sample_lights(config.lights, target, rng)
    background = tuple(float(v) for v in rng.uniform(0.0, 1.0, size=3))
    poses = orbit_poses(config.camera, config.frames, target, rng)
    return SceneSpec(index, split, [table] + objects, lights, ambient, background, poses, target)


def choose(ids, rng: np.random.Generator) -> str:
    if not ids:
        raise PlacementError("the asset library has no model for this class and split")
    return ids[int(rng.integers(len(ids)))]
