"""The native layout (``scenegen.format``): what ``scenegen render`` and ``scenegen convert --to native``
write. Reader and writer; the layout itself is specified in ``scenegen.format``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import format as fmt
from ..dataset import Dataset, DatasetError, Scene, SceneObject, check_frames

NAME = "native"
NEEDS = f"{fmt.DATASET_FILE} (format {fmt.FORMAT_NAME!r})"
OPTIONS: tuple[str, ...] = ()  # it carries its intrinsics and depth unit


def detect(root: Path) -> bool:
    return (root / fmt.DATASET_FILE).is_file()


class NativeScene(Scene):
    def __init__(self, name: str, path: Path, split: str, objects: list[SceneObject], poses: np.ndarray,
                 lights: dict, stamps: np.ndarray | None, passes: tuple[str, ...]):
        self.name, self.path, self.split, self.objects, self.poses = name, path, split, objects, poses
        self.lights, self.stamps, self.passes = lights, stamps, passes

    @property
    def usd_path(self) -> Path:
        """The scene as a USD stage (open with ``pxr.Usd.Stage.Open``)."""
        return self.path / fmt.USD_FILE

    @property
    def has_labels(self) -> bool:
        return "label" in self.passes

    def image(self, index: int, pass_name: str) -> np.ndarray:
        """One pass of frame ``index`` as stored: color (H, W, 3) uint8 RGB, depth (H, W) uint16, label or
        instance (H, W) uint8."""
        self._check_index(index)
        if pass_name not in self.passes:
            raise DatasetError(f"{self.name}: this dataset has no {pass_name} pass (it has {', '.join(self.passes)})")
        return fmt.read_png(fmt.frame_file(self.path, pass_name, index))

    def color(self, index: int) -> np.ndarray:
        return self.image(index, "color")

    def depth(self, index: int) -> np.ndarray:
        return fmt.decode_depth(self.image(index, "depth"))

    def label(self, index: int) -> np.ndarray:
        return self.image(index, "label")

    def instance(self, index: int) -> np.ndarray | None:
        return self.image(index, "instance") if "instance" in self.passes else None


class NativeDataset(Dataset):
    """A native dataset: rendered (``scenegen render``: its recipe, meshes and instance pass) or converted
    from another layout (``scenegen convert``: ``source`` says from what; passes as the source had them)."""

    layout = NAME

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
        if header.get("format_version") not in fmt.READABLE_VERSIONS:
            raise DatasetError(f"{header_path}: format_version {header.get('format_version')} is not one this reader "
                               f"knows ({', '.join(map(str, fmt.READABLE_VERSIONS))})")
        try:
            self.header = header
            self.K = np.asarray(header["intrinsics"], dtype=np.float64)
            self.width = int(header["image_size"]["width"])
            self.height = int(header["image_size"]["height"])
            self.depth_scale = header["depth_scale"]
            self.classes = header["classes"]
            self.splits = {k: list(v) for k, v in header["splits"].items()}
            self.config = header.get("config", {})
            self.passes = tuple(header.get("passes", fmt.PASSES))
        except (KeyError, TypeError) as e:
            raise DatasetError(f"{header_path}: missing or malformed field {e}") from None
        if self.K.shape != (3, 3):
            raise DatasetError(f"{header_path}: intrinsics must be 3x3, got shape {self.K.shape}")
        if self.depth_scale != fmt.DEPTH_SCALE:
            raise DatasetError(f"{header_path}: depth_scale {self.depth_scale}, expected {fmt.DEPTH_SCALE}")
        unknown = set(self.passes) - set(fmt.PASSES)
        if unknown or "color" not in self.passes or "depth" not in self.passes:
            raise DatasetError(f"{header_path}: passes {list(self.passes)} must hold color and depth, and no other "
                               f"than {', '.join(fmt.PASSES)}")
        self.source = header.get("source") or {"layout": NAME, "rendered": True}

    @property
    def rendered(self) -> bool:
        """Written by ``scenegen render`` (with its recipe and meshes), not converted."""
        return "assets" in self.header

    def scene(self, name: str) -> NativeScene:
        path = fmt.scene_dir(self.root, name)
        record_path = path / fmt.SCENE_FILE
        if not record_path.is_file():
            raise DatasetError(f"{name}: no {record_path}")
        try:
            rec = fmt.read_json(record_path)
            objects = [SceneObject(o["instance_id"], o["class_id"], o["class_name"], o["source"], o["model_id"],
                                   float(o["scale"]), np.asarray(o["pose"], dtype=np.float64))
                       for o in rec.get("objects", [])]
            poses = np.asarray([f["pose"] for f in rec["frames"]], dtype=np.float64).reshape(-1, 4, 4)
            stamps = [f.get("stamp") for f in rec["frames"]]
            stamps = np.asarray(stamps, dtype=np.float64) if stamps and all(s is not None for s in stamps) else None
            return NativeScene(name, path, rec["split"], objects, poses, rec.get("lights", {}), stamps, self.passes)
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetError(f"{record_path}: missing or malformed field {e}") from None

    def scene_meshes(self, name: str) -> list[tuple[SceneObject, "trimesh.Trimesh"]]:  # noqa: F821
        """Every object of a rendered scene with its world-space mesh (metres), rebuilt from the asset
        selection recorded in dataset.json (procedural shapes need nothing else; file sources need their files)."""
        from ..assets.library import SelectedLibrary, Selection
        from ..classes import classes

        try:
            protocol = self.header.get("config", {}).get("protocol", "shapenet-scene")
            library = SelectedLibrary(Selection.from_dict(self.header["assets"]), {c.name: c for c in classes(protocol)})
        except (KeyError, TypeError) as e:
            raise DatasetError(f"{self.root / fmt.DATASET_FILE}: no usable asset selection ({e})") from None
        out = []
        for o in self.scene(name).objects:
            mesh = library.load(o.class_name, o.model_id).mesh()
            mesh.apply_scale(o.scale)
            mesh.apply_transform(o.pose)
            out.append((o, mesh))
        return out

    def scene_extent(self, name: str):
        if not self.rendered:
            return None
        meshes = self.scene_meshes(name)
        return (np.min([m.bounds[0] for _, m in meshes], axis=0), np.max([m.bounds[1] for _, m in meshes], axis=0))

    @property
    def has_reference_points(self) -> bool:
        return self.rendered

    def reference_points(self, name: str, spacing: float = 0.005):
        if not self.rendered:
            return None
        from ..surface import sample_surface_points

        return sample_surface_points([(o.class_id, m) for o, m in self.scene_meshes(name)], spacing)

    # -- validation (scenegen.dataset.validate calls these) --
    def validate_scene(self, scene: NativeScene, pixels: bool, notes: list[str]) -> list[str]:
        problems = []
        if self.rendered and not (scene.path / fmt.USD_FILE).is_file():
            problems.append(f"{scene.name}: no {fmt.USD_FILE}")
        expected = self.config.get("frames")
        if expected is not None and len(scene) != expected:
            problems.append(f"{scene.name}: {len(scene)} frames, the config says {expected}")
        class_ids = {c["id"] for c in self.classes}
        for o in scene.objects:
            if o.class_id not in class_ids:
                problems.append(f"{scene.name}: object {o.instance_id} has unknown class id {o.class_id}")
        for i in range(len(scene)):
            missing = [p for p in self.passes if not fmt.frame_file(scene.path, p, i).is_file()]
            if missing:
                problems.append(f"{scene.name} frame {i}: missing {', '.join(missing)}")
        return problems

    def check_frame(self, scene: NativeScene, index: int, class_ids: set[int]) -> list[str]:
        if any(not fmt.frame_file(scene.path, p, index).is_file() for p in self.passes):
            return []  # reported once by validate_scene
        if not self.rendered:
            return check_frames(self, scene, index, class_ids)
        return _check_rendered_frame(self, scene, index, class_ids)


def _check_rendered_frame(ds: NativeDataset, scene: NativeScene, index: int, class_ids: set[int]) -> list[str]:
    """A rendered frame's passes as stored, and the renderer's invariants: every surface pixel has a class,
    instances agree with labels and with scene.json."""
    problems, raw = [], {}
    for p in ds.passes:
        try:
            raw[p] = scene.image(index, p)
        except fmt.UnreadableImage as e:
            problems.append(str(e))
    if problems:
        return problems
    for name in ds.passes:
        dtype, channels = fmt.PASSES[name]
        shape = (ds.height, ds.width) if channels == 1 else (ds.height, ds.width, channels)
        if raw[name].shape != shape or raw[name].dtype != dtype:
            problems.append(f"{name} is {raw[name].dtype}{raw[name].shape}, expected {np.dtype(dtype)}{shape}")
    if problems:
        return problems
    label, inst, depth = raw["label"], raw["instance"], raw["depth"]
    unknown = set(np.unique(label).tolist()) - class_ids
    if unknown:
        problems.append(f"label has unknown class ids {sorted(unknown)}")
    # with sensor noise the depth pass has holes and shifted edges: the clean depth, where kept, is checked
    noisy = ds.config.get("render", {}).get("depth_noise", "none") != "none"
    clean = fmt.frame_file(scene.path, fmt.CLEAN_DEPTH, index)
    if noisy and clean.is_file():
        depth = fmt.read_png(clean)
    mismatch = int(np.count_nonzero((label > 0) != (depth > 0)))
    if mismatch and (not noisy or clean.is_file()):
        problems.append(f"{mismatch} pixels where label and depth disagree on whether there is a surface")
    if np.any((inst > 0) != (label > 0)):
        problems.append("instance and label disagree on which pixels are background")
    inst_class = {o.instance_id: o.class_id for o in scene.objects}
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


# -- writer: scenegen convert --to native (scenegen.convert drives it scene by scene, then finishes) --

def write_scene(ds: Dataset, scene: Scene, out: Path, progress: bool = False) -> None:
    """One scene of ``ds`` (any layout) in native files: every pass it has, its poses and stamps. Depth is
    re-quantised to 0.1 mm (exact for sources stored in mm, 1/5000 m or 0.1 mm)."""
    from tqdm import tqdm

    passes = tuple(p for p in fmt.PASSES if p in ds.passes)
    path = fmt.scene_dir(out, scene.name)
    for p in passes:
        (path / p).mkdir(parents=True, exist_ok=True)
    frames = []
    for i in tqdm(range(len(scene)), desc=f"native {scene.name}", disable=not progress, leave=False):
        f = scene.frame(i)
        images = {"color": f.color, "depth": fmt.encode_depth(f.depth), "label": f.label, "instance": f.instance}
        for p in passes:
            fmt.write_png(fmt.frame_file(path, p, i), images[p])
        frames.append(fmt.frame_record(i, f.pose, None if scene.stamps is None else scene.stamps[i]))
    fmt.write_json_atomic(path / fmt.SCENE_FILE, {"name": scene.name, "split": scene.split, "objects": [],
                                                  "frames": frames})


def finish(ds: Dataset, out: Path) -> list[str]:
    """dataset.json: the source's classes, K, size, splits and passes, and ``source``, where it came from."""
    passes = tuple(p for p in fmt.PASSES if p in ds.passes)
    fmt.write_json_atomic(out / fmt.DATASET_FILE, fmt.converted_header(ds.classes, ds.K, ds.width, ds.height,
                                                                       ds.splits, passes, ds.source))
    return []


def open(root: Path, spec) -> NativeDataset:  # noqa: A001 - the layout interface's name
    return NativeDataset(root)
