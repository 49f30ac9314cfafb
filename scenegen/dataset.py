"""The one dataset interface every layout adapter implements (``scenegen.layouts``), and its checks.

Networks, KinectFusion and the tables read datasets only through ``Dataset`` and ``Scene``, so they
never ask which layout they read: the native one (``scenegen.format``, what ``scenegen render``
writes), RGB-D Scenes v2, the DA-RNN authors' releases, or a TUM RGB-D sequence. Open one with
``scenegen.layouts.open_dataset(path)``.

Conventions, the same for every layout: poses camera-to-world (4, 4) float64 in OpenCV axes (x right,
y down, z forward), NaN where the layout has no pose for a frame (TUM frames outside the ground truth);
depth (H, W) float32 metres, 0 = no measurement; labels (H, W) uint8 class ids with background 0 and
``IGNORE`` (255) where a pixel has no label (real data: no depth, or no labelled point agrees with it),
left out of training and scoring.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .errors import UserError

#: Label value of a pixel without a label: left out of the loss and of every score.
IGNORE = 255
PASS_NAMES = ("color", "depth", "label", "instance")


class DatasetError(UserError, ValueError):
    """The folder is not a readable dataset (or a file in it contradicts its layout)."""


@dataclass
class Frame:
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 = none
    label: np.ndarray | None  # (H, W) uint8 class id, IGNORE = no label; None: the layout has no labels
    instance: np.ndarray | None  # (H, W) uint8 instance id; None: the layout has no instances
    pose: np.ndarray  # (4, 4) camera to world, OpenCV axes (NaN: unknown)


@dataclass
class SceneObject:
    """An object of a rendered scene (native layout)."""
    instance_id: int
    class_id: int
    class_name: str
    source: str
    model_id: str
    scale: float
    pose: np.ndarray  # (4, 4) object to world, applied to scale * vertices


class Scene:
    """One video. Subclasses set ``name``, ``split``, ``poses`` (N, 4, 4) and ``stamps`` (N,) seconds (or
    None), and read the passes in ``color``, ``depth``, ``label`` and ``instance``."""

    name: str
    split: str
    poses: np.ndarray
    stamps: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.poses)

    def _check_index(self, index: int) -> None:
        if not 0 <= index < len(self):
            raise IndexError(f"{self.name} has {len(self)} frames, no frame {index}")

    def color(self, index: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        raise NotImplementedError

    def depth(self, index: int) -> np.ndarray:
        """(H, W) float32 metres, 0 = none."""
        raise NotImplementedError

    def label(self, index: int) -> np.ndarray:
        """(H, W) uint8 class ids (``IGNORE``: no label); DatasetError when the layout has none."""
        raise DatasetError(f"{self.name}: this dataset has no labels")

    def instance(self, index: int) -> np.ndarray | None:
        """(H, W) uint8 instance ids, or None when the layout has none."""
        return None

    def frame(self, index: int) -> Frame:
        """All passes of frame ``index``."""
        self._check_index(index)
        label = self.label(index) if self.has_labels else None
        return Frame(self.color(index), self.depth(index), label, self.instance(index), self.poses[index])

    @property
    def has_labels(self) -> bool:
        return True


class Dataset:
    """A dataset in any layout: ``open_dataset(root).scene("scene_0050").frame(0).depth``.

    Attributes every adapter sets: ``root``, ``layout`` (its name in ``scenegen.layouts.LAYOUTS``),
    ``K`` (3, 3) float64, ``width``, ``height``, ``classes`` [{id, name, color}] (id = list index;
    empty when the layout has no labels), ``splits`` {name: [scene names]}, ``passes`` (which of
    color, depth, label, instance it carries), ``source`` (a dict saying what the data is and which
    options read it)."""

    root: Path
    layout: str
    K: np.ndarray
    width: int
    height: int
    classes: list[dict]
    splits: dict[str, list[str]]
    passes: tuple[str, ...] = PASS_NAMES
    source: dict = {}

    @property
    def has_labels(self) -> bool:
        return "label" in self.passes

    def scene_names(self, split: str | None = None) -> list[str]:
        if split is None:
            return [n for s in self.splits.values() for n in s]
        if split not in self.splits:
            raise KeyError(f"no split {split!r}; the dataset has {sorted(self.splits)}")
        return list(self.splits[split])

    def scene(self, name: str) -> Scene:
        raise NotImplementedError

    def scenes(self, split: str | None = None):
        for name in self.scene_names(split):
            yield self.scene(name)

    def require_scene(self, name: str) -> None:
        """A one-line error naming the scenes there are when ``name`` is not one of them."""
        names = self.scene_names()
        if name not in names:
            more = ", ..." if len(names) > 4 else ""
            raise DatasetError(f"{self.root} has no scene {name!r} (it has {', '.join(names[:4])}{more})")

    def scene_extent(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo (3,), hi (3,)) world box of what the scene holds (to place a map), or None when the layout
        does not know it (the map is then placed around the first frame's points)."""
        return None

    @property
    def has_reference_points(self) -> bool:
        """Whether ``reference_points`` gives labelled 3D points (without computing them)."""
        return False

    def reference_points(self, name: str, spacing: float = 0.005) -> tuple[np.ndarray, np.ndarray] | None:
        """Labelled 3D points of the scene (P, 3) world metres and class ids (P,) for the 3D point table
        (the paper's Table 4), or None when the layout has none: the native layout samples its meshes'
        surfaces about every ``spacing``, RGB-D Scenes v2 gives its labelled cloud."""
        return None

    def describe(self) -> str:
        """One line: layout, scenes per split, frame size, intrinsics."""
        n = ", ".join(f"{len(v)} {k}" for k, v in self.splits.items())
        K = self.K
        return (f"{self.root}: {self.layout}, {n} scenes, {self.width}x{self.height}, fx {K[0, 0]:g} fy {K[1, 1]:g} "
                f"cx {K[0, 2]:g} cy {K[1, 2]:g}, passes {', '.join(self.passes)}")


@dataclass
class ValidationReport:
    scenes: int = 0
    frames: int = 0
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # facts found in checking (e.g. which intrinsics fit)

    @property
    def ok(self) -> bool:
        return not self.problems


def check_frames(ds: Dataset, scene: Scene, index: int, class_ids: set[int]) -> list[str]:
    """The checks every layout's frames pass: they read, have the dataset's size and dtypes, and carry only
    known class ids."""
    problems = []
    try:
        f = scene.frame(index)
    except (UserError, OSError) as e:
        return [str(e)]
    shape = (ds.height, ds.width)
    for name, image, channels, dtype in (("color", f.color, 3, np.uint8), ("depth", f.depth, 1, np.float32),
                                         ("label", f.label, 1, np.uint8), ("instance", f.instance, 1, np.uint8)):
        if image is None:
            continue
        want = shape if channels == 1 else (*shape, channels)
        if image.shape != want or image.dtype != dtype:
            problems.append(f"{name} is {image.dtype}{image.shape}, expected {np.dtype(dtype)}{want}")
    if not problems and f.label is not None:
        unknown = set(np.unique(f.label).tolist()) - class_ids - {IGNORE}
        if unknown:
            problems.append(f"label has unknown class ids {sorted(unknown)}")
    return problems


def validate(root, pixels: bool = True, progress: bool = False, **options) -> ValidationReport:
    """Check every scene and (with ``pixels``) every frame of a dataset in any layout: the layout's own
    checks (``validate_scene`` of its adapter: files, frame counts, the data against the layout's
    conventions) and, per frame, readable images of the right size, dtype and class ids. ``options``:
    ``scenegen.layouts.DataSpec``'s (format, intrinsics, depth_scale).

    Raises DatasetError when the dataset cannot be opened; everything else is collected as problems."""
    from .layouts import open_dataset

    ds = open_dataset(root, **options)
    report = ValidationReport()
    class_ids = {c["id"] for c in ds.classes}
    bar = tqdm(ds.scene_names(), desc="validate", unit="scene", disable=not progress)
    for name in bar:
        try:
            scene = ds.scene(name)
        except DatasetError as e:
            report.problems.append(str(e))
            continue
        report.scenes += 1
        own = getattr(ds, "validate_scene", None)
        if own is not None:
            report.problems.extend(own(scene, pixels, report.notes))
        for i in range(len(scene)):
            report.frames += 1
            if pixels:
                report.problems.extend(f"{name} frame {i}: {p}" for p in
                                       (ds.check_frame(scene, i, class_ids) if hasattr(ds, "check_frame")
                                        else check_frames(ds, scene, i, class_ids)))
    return report
