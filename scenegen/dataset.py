"""Reading and validating datasets written by ``scenegen render`` (layout in ``scenegen.format``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import format as fmt
from .errors import UserError


class DatasetError(UserError, ValueError):
    """The folder is not a readable dataset."""


@dataclass
class Frame:
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 = none
    label: np.ndarray  # (H, W) uint8 class id
    instance: np.ndarray  # (H, W) uint8 instance id
    pose: np.ndarray  # (4, 4) camera to world, OpenCV axes


@dataclass
class SceneObject:
    instance_id: int
    class_id: int
    class_name: str
    source: str
    model_id: str
    scale: float
    pose: np.ndarray  # (4, 4) object to world, applied to scale * vertices


@dataclass
class Scene:
    name: str
    path: Path
    split: str
    objects: list[SceneObject]
    poses: np.ndarray  # (N, 4, 4) camera to world per frame
    lights: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def usd_path(self) -> Path:
        """The scene as a USD stage (open with ``pxr.Usd.Stage.Open``)."""
        return self.path / fmt.USD_FILE

    def image(self, index: int, pass_name: str) -> np.ndarray:
        """One pass of frame ``index`` as stored: color (H, W, 3) uint8 RGB, depth (H, W) uint16, label or
        instance (H, W) uint8. Reading one pass is a quarter of ``frame``'s decoding."""
        if not 0 <= index < len(self.poses):
            raise IndexError(f"{self.name} has {len(self.poses)} frames, no frame {index}")
        return fmt.read_png(fmt.frame_file(self.path, pass_name, index))

    def depth(self, index: int) -> np.ndarray:
        """(H, W) float32 metres, 0 = none."""
        return fmt.decode_depth(self.image(index, "depth"))

    def frame(self, index: int) -> Frame:
        """All passes of frame ``index``."""
        read = lambda p: self.image(index, p)  # noqa: E731
        return Frame(read("color"), self.depth(index), read("label"), read("instance"), self.poses[index])


class Dataset:
    """A scenegen dataset: ``Dataset(root).scene("scene_0050").frame(0).depth``."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        header_path = self.root / fmt.DATASET_FILE
        if not header_path.is_file():
            raise DatasetError(f"{self.root} is not a dataset: no {fmt.DATASET_FILE}")
        try:
            header = fmt.read_json(header_path)
        except ValueError as e:
            raise DatasetError(f"{header_path} is not valid JSON: {e}") from None
        if header.get("format") != fmt.FORMAT_NAME:
            raise DatasetError(f"{header_path}: format is {header.get('format')!r}, expected {fmt.FORMAT_NAME!r}")
        if header.get("format_version") != fmt.FORMAT_VERSION:
            raise DatasetError(f"{header_path}: format_version {header.get('format_version')} is not "
                               f"{fmt.FORMAT_VERSION}, the one this reader knows")
        try:
            self.header = header
            self.K = np.asarray(header["intrinsics"], dtype=np.float64)
            self.width = int(header["image_size"]["width"])
            self.height = int(header["image_size"]["height"])
            self.depth_scale = header["depth_scale"]
            self.classes = header["classes"]
            self.splits = {k: list(v) for k, v in header["splits"].items()}
            self.config = header["config"]
        except (KeyError, TypeError) as e:
            raise DatasetError(f"{header_path}: missing or malformed field {e}") from None
        if self.K.shape != (3, 3):
            raise DatasetError(f"{header_path}: intrinsics must be 3x3, got shape {self.K.shape}")
        if self.depth_scale != fmt.DEPTH_SCALE:
            raise DatasetError(f"{header_path}: depth_scale {self.depth_scale}, expected {fmt.DEPTH_SCALE}")

    def scene_names(self, split: str | None = None) -> list[str]:
        if split is None:
            return [n for s in self.splits.values() for n in s]
        if split not in self.splits:
            raise KeyError(f"no split {split!r}; the dataset has {sorted(self.splits)}")
        return list(self.splits[split])

    def scene(self, name: str) -> Scene:
        path = fmt.scene_dir(self.root, name)
        record_path = path / fmt.SCENE_FILE
        if not record_path.is_file():
            raise DatasetError(f"{name}: no {record_path}")
        try:
            rec = fmt.read_json(record_path)
            objects = [SceneObject(o["instance_id"], o["class_id"], o["class_name"], o["source"], o["model_id"],
                                   float(o["scale"]), np.asarray(o["pose"], dtype=np.float64)) for o in rec["objects"]]
            poses = np.asarray([f["pose"] for f in rec["frames"]], dtype=np.float64).reshape(-1, 4, 4)
            return Scene(name, path, rec["split"], objects, poses, rec.get("lights", {}))
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetError(f"{record_path}: missing or malformed field {e}") from None

    def scenes(self, split: str | None = None):
        for name in self.scene_names(split):
            yield self.scene(name)

    def scene_meshes(self, name: str) -> list[tuple[SceneObject, "trimesh.Trimesh"]]:  # noqa: F821
        """Every object of a scene with its world-space mesh (metres), rebuilt from the asset selection
        recorded in dataset.json (procedural shapes need nothing else; file sources need their files)."""
        from .assets.library import SelectedLibrary, Selection
        from .classes import classes

        try:
            library = SelectedLibrary(Selection.from_dict(self.header["assets"]), {c.name: c for c in classes()})
        except (KeyError, TypeError) as e:
            raise DatasetError(f"{self.root / fmt.DATASET_FILE}: no usable asset selection ({e})") from None
        out = []
        for o in self.scene(name).objects:
            mesh = library.load(o.class_name, o.model_id).mesh()
            mesh.apply_scale(o.scale)
            mesh.apply_transform(o.pose)
            out.append((o, mesh))
        return out


@dataclass
class ValidationReport:
    scenes: int = 0
    frames: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def validate(root: Path | str, pixels: bool = True, progress: bool = False) -> ValidationReport:
    """Check every scene and (with ``pixels``) every image of a dataset.

    Raises DatasetError when the header cannot be read; everything else is
    collected as problems: missing files, wrong sizes or dtypes, unknown class
    or instance ids, an instance whose class differs from its scene.json entry,
    and pixels where label > 0 and depth > 0 disagree.
    """
    ds = Dataset(root)
    report = ValidationReport()
    class_ids = {c["id"] for c in ds.classes}
    names = ds.scene_names()
    expected_frames = ds.config.get("frames")
    bar = tqdm(names, desc="validate", unit="scene", disable=not progress)
    for name in bar:
        try:
            scene = ds.scene(name)
        except DatasetError as e:
            report.problems.append(str(e))
            continue
        report.scenes += 1
        if not (scene.path / fmt.USD_FILE).is_file():
            report.problems.append(f"{name}: no {fmt.USD_FILE}")
        if expected_frames is not None and len(scene) != expected_frames:
            report.problems.append(f"{name}: {len(scene)} frames, the config says {expected_frames}")
        inst_class = {o.instance_id: o.class_id for o in scene.objects}
        for o in scene.objects:
            if o.class_id not in class_ids:
                report.problems.append(f"{name}: object {o.instance_id} has unknown class id {o.class_id}")
        for i in range(len(scene)):
            report.frames += 1
            missing = [p for p in fmt.PASSES if not fmt.frame_file(scene.path, p, i).is_file()]
            if missing:
                report.problems.append(f"{name} frame {i}: missing {', '.join(missing)}")
                continue
            if pixels:
                report.problems.extend(f"{name} frame {i}: {p}" for p in _check_frame(ds, scene, i, class_ids, inst_class))
    return report


def _check_frame(ds: Dataset, scene: Scene, index: int, class_ids: set[int], inst_class: dict[int, int]) -> list[str]:
    problems, raw = [], {}
    for p in fmt.PASSES:
        try:
            raw[p] = scene.image(index, p)
        except fmt.UnreadableImage as e:
            problems.append(str(e))
    if problems:
        return problems
    for name, (dtype, channels) in fmt.PASSES.items():
        shape = (ds.height, ds.width) if channels == 1 else (ds.height, ds.width, channels)
        if raw[name].shape != shape or raw[name].dtype != dtype:
            problems.append(f"{name} is {raw[name].dtype}{raw[name].shape}, expected {np.dtype(dtype)}{shape}")
    if problems:
        return problems
    label, inst, depth = raw["label"], raw["instance"], raw["depth"]
    unknown = set(np.unique(label).tolist()) - class_ids
    if unknown:
        problems.append(f"label has unknown class ids {sorted(unknown)}")
    mismatch = int(np.count_nonzero((label > 0) != (depth > 0)))
    if mismatch:
        problems.append(f"{mismatch} pixels where label and depth disagree on whether there is a surface")
    if np.any((inst > 0) != (label > 0)):
        problems.append("instance and label disagree on which pixels are background")
    for iid in np.unique(inst).tolist():
        if iid == 0:
            continue
        if iid not in inst_class:
            problems.append(f"instance id {iid} is not in scene.json")
            continue
        classes = np.unique(label[inst == iid]).tolist()
        if classes != [inst_class[iid]]:
            problems.append(f"instance {iid} has class ids {classes}, scene.json says {inst_class[iid]}")
    return problems
