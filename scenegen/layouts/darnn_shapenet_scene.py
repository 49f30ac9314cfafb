"""The DA-RNN authors' ShapeNet Scene: ``data/SSSS/FFFF_rgba.png`` (alpha 0 off the rendered surfaces),
``_depth.png``, ``_label.png``, ``_meta.mat``; ``train.txt``, ``val.txt``. Classes 0-7: background, table,
tvmonitor, bottle, mug, can, keyboard, cap (their shapenet_scene.py) -- the native classes, with monitor
named tvmonitor. Reader and writer: ``darnn_release``."""
from __future__ import annotations

from .common import class_list
from .darnn_release import Release

CLASS_NAMES = ("background", "table", "tvmonitor", "bottle", "mug", "can", "keyboard", "cap")
CLASS_COLOURS = [(0, 0, 0), (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255), (0, 255, 255),
                 (188, 0, 0)]
LAYOUT = Release("darnn-shapenet-scene", sep="_", color="rgba", digits=4, classes=class_list(CLASS_NAMES, CLASS_COLOURS))
