"""Generator configuration: dataclasses whose defaults are the ShapeNet Scene protocol.

Every number the generator uses lives here, so that ``dataset.json`` records the
complete recipe of a dataset and a resumed run can check it is continuing the
same one.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any, get_type_hints

#: Protocol image size and intrinsics; other sizes scale these (see ``RenderConfig.intrinsics``).
PROTOCOL_WIDTH, PROTOCOL_HEIGHT = 640, 480
PROTOCOL_FX = PROTOCOL_FY = 700.0
PROTOCOL_CX, PROTOCOL_CY = 320.0, 240.0
#: The Kinect v1's colour focal length at 640x480 (RGB-D Scenes v2's readers, the authors' camera.json).
KINECT_FOCAL = 570.3


@dataclass
class PlacementConfig:
    """How the table-top objects are chosen and placed."""

    objects_per_scene: int = 5  # distinct classes drawn from the six table-top classes
    margin: float = 0.02  # metres between footprints and to the table edge
    max_tries: int = 1000  # rejection-sampling attempts per object
    layout_attempts: int = 20  # whole layouts restarted when one object cannot fit


@dataclass
class CameraConfig:
    """Orbit around the table-top centre; angles in degrees."""

    distance: float = 1.2
    elevation_min: float = 30.0
    elevation_max: float = 40.0
    azimuth_step: float = 2.5
    azimuth_noise: float = 0.1  # std of the per-frame azimuth step noise
    elevation_noise: float = 0.1  # std of the elevation random walk step
    roll_noise: float = 0.1  # std of the roll random walk step


@dataclass
class WalkConfig:
    """The room protocol's handheld path: a person walking a loop around the room's furniture at 30 frames/s,
    looking at its tables; lengths in metres, angles in degrees."""

    fps: float = 30.0
    speed: float = 0.35  # walking speed, m/s
    wall_clearance: float = 0.6  # the loop keeps this far inside the walls
    furniture_clearance: float = 0.4  # and this far outside every piece of furniture
    wobble: float = 0.1  # the loop's radius varies by up to this fraction
    height_min: float = 1.2  # the camera's height above the floor (held in the hand or at the eye)
    height_max: float = 1.6
    bob: float = 0.02  # the step's up-and-down, metres at 1.8 Hz
    look_period: float = 12.0  # seconds to turn from one table to the other and back
    shake_position: float = 0.004  # std of the hand's shake, metres (smoothed over shake_frames)
    shake_angle: float = 0.4  # std of the hand's turn and roll shake, degrees
    shake_frames: float = 4.0  # std, in frames, of the Gaussian that smooths the shake


@dataclass
class RoomConfig:
    """What stands in a room (protocol rgbd-scenes): a sofa with a coffee table before it, a table with office
    chairs around it, and table-top objects on both tables."""

    chairs_min: int = 1
    chairs_max: int = 2
    objects_min: int = 2  # table-top objects per table (classes drawn with repeats)
    objects_max: int = 4
    furniture_margin: float = 0.15  # metres between pieces of furniture
    coffee_table_gap: float = 0.35  # from the sofa's front to the coffee table
    layout_attempts: int = 400  # room layouts tried before giving up (the second half with chairs_min chairs)
    light_count_min: int = 2  # point lights under the ceiling
    light_count_max: int = 4
    light_energy: float = 1.2  # irradiance scale at table height, as LightConfig's energy
    walk: WalkConfig = field(default_factory=WalkConfig)


@dataclass
class LightConfig:
    """Point lights around the scene plus ambient light; angles in degrees.

    ``energy`` is the protocol's light strength. pyrender's point lights fall off
    with the squared distance, so a light of energy E at distance d gets
    intensity ``E * d**2 * intensity_scale``: its irradiance at the table is
    E * intensity_scale whatever its distance, as in the protocol's renderer.
    """

    count_min: int = 4
    count_max: int = 6
    distance_min: float = 8.0
    distance_max: float = 12.0
    elevation_min: float = 0.0
    elevation_max: float = 90.0
    energy_mean: float = 3.0
    energy_std: float = 0.5
    ambient_min: float = 0.0
    ambient_max: float = 1.0
    intensity_scale: float = 0.25


@dataclass
class RenderConfig:
    width: int = PROTOCOL_WIDTH
    height: int = PROTOCOL_HEIGHT
    znear: float = 0.05
    zfar: float = 20.0
    png_compression: int = 1  # ISA-L deflate level (0-3) for the PNGs (scenegen.format.encode_png)
    depth_noise: str = "none"  # none | kinect-v1 | azure (scenegen.noise); the ShapeNet Scene protocol is clean
    keep_clean_depth: bool = False  # with noise: the clean depth too, in depth_clean/
    focal: float = PROTOCOL_FX  # pixels at 640x480 (the room protocol: the Kinect's 570.3)

    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels: the protocol's values scaled to this image size."""
        sx = self.width / PROTOCOL_WIDTH
        sy = self.height / PROTOCOL_HEIGHT
        return self.focal * sx, self.focal * sy, PROTOCOL_CX * sx, PROTOCOL_CY * sy


@dataclass
class AssetConfig:
    """Where shapes come from (the sources' order per class is the manifest's)."""

    shapenet_root: str | None = None
    assets_dir: str | None = None
    assets_up: str = "z"  # axis that is up in --assets-dir files: "z" or "y"



@dataclass
class GeneratorConfig:
    """Everything that determines the bytes of a dataset."""

    scenes: int = 100  # train + test
    frames: int = 100
    seed: int = 0
    val_scenes: int = 0  # rendered after the test scenes, with object instances of their own
    protocol: str = "shapenet-scene"  # or "rgbd-scenes": rooms along handheld paths (scenegen.room)
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lights: LightConfig = field(default_factory=LightConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    assets: AssetConfig = field(default_factory=AssetConfig)

    @property
    def train_scenes(self) -> int:
        """The first half of the scenes (rounded up) train, the rest test."""
        return (self.scenes + 1) // 2

    @property
    def total_scenes(self) -> int:
        """Every scene rendered: train, test, then val."""
        return self.scenes + self.val_scenes

    def split_of(self, index: int) -> str:
        """The split of scene ``index``: ``train`` below train_scenes, ``test`` below scenes, ``val`` after."""
        return "train" if index < self.train_scenes else "test" if index < self.scenes else "val"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def for_protocol(cls, protocol: str, **overrides: Any) -> "GeneratorConfig":
        """A protocol's defaults: ``rgbd-scenes`` has 14 videos (7 train, 7 test) of 600 frames (20 s at 30
        frames/s), Kinect v1 depth noise and the Kinect's focal length. ``overrides`` are GeneratorConfig
        fields, or RenderConfig fields given as ``render_<name>``."""
        if protocol not in PROTOCOL_DEFAULTS:
            raise ValueError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOL_DEFAULTS)}")
        top, render = dict(PROTOCOL_DEFAULTS[protocol][0]), dict(PROTOCOL_DEFAULTS[protocol][1])
        for key, value in overrides.items():
            if key.startswith("render_"):
                render[key[len("render_"):]] = value
            else:
                top[key] = value
        return cls(protocol=protocol, render=RenderConfig(**render), **top)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "GeneratorConfig":
        return _from_dict(cls, data)


#: Each protocol's defaults: (GeneratorConfig fields, RenderConfig fields).
PROTOCOL_DEFAULTS: dict[str, tuple[dict, dict]] = {
    "shapenet-scene": ({}, {}),
    "rgbd-scenes": ({"scenes": 14, "frames": 600}, {"depth_noise": "kinect-v1", "focal": KINECT_FOCAL}),
}


def _from_dict(cls, data: dict[str, Any]):
    """Build dataclass ``cls`` from nested dicts; unknown keys are an error."""
    hints = get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s): {', '.join(unknown)}")
    kwargs = {}
    for name, value in data.items():
        kind = hints[name]
        kwargs[name] = _from_dict(kind, value) if is_dataclass(kind) else value
    return cls(**kwargs)
