"""The DA-RNN authors' ShapeNet Scene: ``data/SSSS/FFFF_rgba.png`` (alpha 0 off the rendered surfaces),
``_depth.png``, ``_label.png``, ``_meta.mat``; ``train.txt``, ``val.txt``. Classes 0-7: background, table,
tvmonitor, bottle, mug, can, keyboard, cap (their shapenet_scene.py) -- the native classes, with monitor
named tvmonitor. Shared reader and writer: ``darnn_release``."""
from __future__ import annotations

from pathlib import Path

from . import darnn_release
from .common import class_list

NAME = "darnn-shapenet-scene"
CLASS_NAMES = ("background", "table", "tvmonitor", "bottle", "mug", "can", "keyboard", "cap")
CLASS_COLOURS = [(0, 0, 0), (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255), (0, 255, 255),
                 (188, 0, 0)]
RELEASE = darnn_release.Release(NAME, sep="_", color="rgba", digits=4, classes=class_list(CLASS_NAMES, CLASS_COLOURS))
NEEDS = RELEASE.needs


def detect(root: Path) -> bool:
    return RELEASE.detect(root)


def open(root: Path, spec):  # noqa: A001 - the layout interface's name
    return darnn_release.open_release(root, spec, RELEASE)


def write_scene(ds, scene, out: Path, progress: bool = False) -> None:
    darnn_release.write_scene(RELEASE, ds, scene, out, progress)


def finish(ds, out: Path) -> list[str]:
    return darnn_release.finish(RELEASE, ds, out)
