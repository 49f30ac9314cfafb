"""Dataset layouts: one adapter module per public layout behind ``scenegen.dataset.Dataset``.

============================  ===============================================================
``native``                    what ``scenegen render`` writes (``scenegen.format``)
``rgbd-scenes-v2``            RGB-D Scenes v2 (Lai et al. 2014): imgs/scene_NN, pc/NN.ply/.label/.pose
``darnn-rgbd-scene``          the DA-RNN authors' RGB-D Scene with dense labels (-color/-depth/-label/-meta.mat)
``darnn-shapenet-scene``      the DA-RNN authors' ShapeNet Scene (_rgba/_depth/_label/_meta.mat)
``tum``                       one TUM RGB-D benchmark sequence (rgb.txt, depth.txt, groundtruth.txt)
============================  ===============================================================

``open_dataset(path)`` detects the layout from the folder (``format=`` forces one); ``DataSpec`` holds a
dataset's path with the options that read it, so that it can be recorded and opened again. Each adapter
(a module, or for the authors' two layouts a ``darnn_release.Release``) has ``NAME``, ``NEEDS`` (what
detection looks for), ``detect(root)``, ``open(root, spec)``, ``OPTIONS`` (the reading options it takes)
and, to write the layout (``scenegen convert``), ``write_scene(ds, scene, out, progress)`` and
``finish(ds, out)`` (its index files; returns notes on what the layout could not hold).
"""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

from ..dataset import Dataset, DatasetError
from . import darnn_rgbd_scene, darnn_shapenet_scene, native, rgbd_scenes_v2, tum

#: name -> adapter, in detection order
LAYOUTS = {m.NAME: m for m in (native, darnn_rgbd_scene.LAYOUT, darnn_shapenet_scene.LAYOUT, rgbd_scenes_v2, tum)}
LAYOUT_NAMES = tuple(LAYOUTS)


@dataclass(frozen=True)
class DataSpec:
    """A dataset folder and how to read it: recorded with results, opened again by ``open_dataset``.

    format: a layout name (None: detected); intrinsics (fx, fy, cx, cy) and depth_scale (raw units per
    metre) for layouts that do not carry them; size (width, height): frames resampled to it (K scaled);
    frame_step: every this many-th frame of each video; swap_splits: train and test exchanged (the second
    fold of a two-fold cross-validation); val_from_train: for a dataset without a val split, the last this
    many training videos (after any swap) become it."""

    path: str
    format: str | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    depth_scale: float | None = None
    size: tuple[int, int] | None = None
    frame_step: int = 1
    swap_splits: bool = False
    val_from_train: int = 0

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> DataSpec:
        d = dict(d)
        for k in ("intrinsics", "size"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)

    @classmethod
    def from_options(cls, path, format: str | None = None, intrinsics: str | None = None,
                     depth_scale: float | None = None, **views) -> DataSpec:
        """From command-line options (``--format``, ``--intrinsics FX,FY,CX,CY``, ``--depth-scale``)."""
        if format is not None and format not in LAYOUTS:
            raise DatasetError(f"unknown --format {format!r}; expected one of {', '.join(LAYOUTS)}")
        return cls(str(path), format, _intrinsics(intrinsics), depth_scale, **views)

    @property
    def reader_options(self) -> dict:
        """The options that read the files (not the views over them)."""
        return {"format": self.format, "intrinsics": self.intrinsics, "depth_scale": self.depth_scale}


def detect(root: Path | str) -> str:
    """The layout of a folder; a one-line DatasetError naming every layout and what it needs when none fits."""
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"{root} does not exist")
    if not root.is_dir():
        raise DatasetError(f"{root} is not a folder")
    for name, mod in LAYOUTS.items():
        if mod.detect(root):
            return name
    needs = "; ".join(f"{name}: {mod.NEEDS}" for name, mod in LAYOUTS.items())
    raise DatasetError(f"{root} is in no known dataset layout ({needs}); --format NAME forces one")


def open_dataset(data, format: str | None = None, intrinsics=None, depth_scale: float | None = None,
                 size: tuple[int, int] | None = None, frame_step: int = 1) -> Dataset:
    """A Dataset from a folder (any layout), a ``DataSpec`` or an opened Dataset (returned as it is)."""
    if isinstance(data, Dataset):
        return data
    spec = data if isinstance(data, DataSpec) else DataSpec(str(data), format, _intrinsics(intrinsics),
                                                           depth_scale, size, frame_step)
    root = Path(spec.path)
    name = spec.format or detect(root)
    if name not in LAYOUTS:
        raise DatasetError(f"unknown --format {name!r}; expected one of {', '.join(LAYOUTS)}")
    if spec.depth_scale is not None and not spec.depth_scale > 0:
        raise DatasetError(f"--depth-scale must be positive, got {spec.depth_scale:g}")
    if not root.is_dir():
        raise DatasetError(f"{root} {'is not a folder' if root.exists() else 'does not exist'}")
    mod = LAYOUTS[name]
    for option, value in (("--intrinsics", spec.intrinsics), ("--depth-scale", spec.depth_scale)):
        if value is not None and option not in mod.OPTIONS:
            raise DatasetError(f"{name} carries its own {option[2:].replace('-', ' ')}; {option} is for the layouts "
                               f"that do not ({', '.join(n for n, m in LAYOUTS.items() if option in m.OPTIONS)})")
    if spec.format and not mod.detect(root):
        raise DatasetError(f"{root} is not in the {name} layout: it needs {mod.NEEDS}")
    ds = mod.open(root, spec)
    from .views import FrameStep, Resized, SwappedSplits, ValFromTrain

    if spec.swap_splits:
        ds = SwappedSplits(ds)
    if spec.val_from_train and "val" not in ds.splits:
        ds = ValFromTrain(ds, spec.val_from_train)
    if spec.frame_step != 1:
        ds = FrameStep(ds, spec.frame_step)
    if spec.size is not None and tuple(spec.size) != (ds.width, ds.height):
        ds = Resized(ds, *spec.size)
    return ds


def _intrinsics(value) -> tuple[float, float, float, float] | None:
    """--intrinsics FX,FY,CX,CY (a string or four numbers) as a tuple; a one-line error otherwise."""
    if value is None:
        return None
    try:
        parts = tuple(float(v) for v in (re.split(r"[,\s]+", value.strip()) if isinstance(value, str) else value))
    except (TypeError, ValueError):
        parts = ()
    if len(parts) != 4 or not (parts[0] > 0 and parts[1] > 0):
        raise DatasetError(f"--intrinsics {value!r}: expected FX,FY,CX,CY (four numbers, focal lengths positive)")
    return parts


def parse_intrinsics(value: str | None) -> tuple[float, float, float, float] | None:
    """--intrinsics FX,FY,CX,CY as four numbers (None stays None); a one-line DatasetError otherwise."""
    return _intrinsics(value)
