"""The DA-RNN authors' RGB-D Scene (their release of RGB-D Scenes v2 with dense labels):
``data/scene_XX/NNNNN-color.png``, ``-depth.png``, ``-label.png``, ``-meta.mat``; ``train.txt``, ``val.txt``.
Classes 0-9: background, bowl, cap, cereal_box, coffee_mug, coffee_table, office_chair, soda_can, sofa,
table (their rgbd_scene.py, with its label colours). Shared reader and writer: ``darnn_release``."""
from __future__ import annotations

from pathlib import Path

from . import darnn_release
from .rgbd_scenes_v2 import CLASSES

NAME = "darnn-rgbd-scene"
RELEASE = darnn_release.Release(NAME, sep="-", color="color", digits=5, classes=CLASSES)
NEEDS = RELEASE.needs


def detect(root: Path) -> bool:
    return RELEASE.detect(root)


def open(root: Path, spec):  # noqa: A001 - the layout interface's name
    return darnn_release.open_release(root, spec, RELEASE)


def write_scene(ds, scene, out: Path, progress: bool = False) -> None:
    darnn_release.write_scene(RELEASE, ds, scene, out, progress)


def finish(ds, out: Path) -> list[str]:
    return darnn_release.finish(RELEASE, ds, out)
