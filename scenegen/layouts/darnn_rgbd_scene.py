"""The DA-RNN authors' RGB-D Scene (their release of RGB-D Scenes v2 with dense labels):
``data/scene_XX/NNNNN-color.png``, ``-depth.png``, ``-label.png``, ``-meta.mat``; ``train.txt``, ``val.txt``.
Classes 0-9: background, bowl, cap, cereal_box, coffee_mug, coffee_table, office_chair, soda_can, sofa,
table (their rgbd_scene.py, with its label colours). Reader and writer: ``darnn_release``."""
from __future__ import annotations

from .darnn_release import Release
from .rgbd_scenes_v2 import CLASSES

LAYOUT = Release("darnn-rgbd-scene", sep="-", color="color", digits=5, classes=CLASSES)
