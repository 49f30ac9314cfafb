"""The paper's published numbers (Xiang & Fox, RSS 2017), for the report beside ours.

Table 3 is on ShapeNet Scene, the protocol this toolkit renders; Tables 1, 2 and 4 are on RGB-D Scenes
(v2, real Kinect video), with its classes under DA-RNN's names (``scenegen.layouts.rgbd_scenes_v2``).
"""
from scenegen.layouts.rgbd_scenes_v2 import CLASS_NAMES

_SHAPENET = ("background", "bottle", "can", "cap", "keyboard", "monitor", "mug", "table")
_RGBD = CLASS_NAMES  # RGB-D Scenes v2 in the authors' numbering


def _columns(classes: tuple[str, ...], keys: list, rows: list[tuple[float, ...]], mean: tuple[float, ...]) -> dict:
    """{key: {class: value, "mean": value}} from a table printed class by class (rows) with one column per key."""
    return {k: {**{c: r[j] for c, r in zip(classes, rows)}, "mean": mean[j]} for j, k in enumerate(keys)}


_INPUT_KEYS = [(m, i) for m in ("fcn", "darnn") for i in ("rgb", "depth", "normal", "rgbd")]

# Table 3 (ShapeNet Scene), pixel IoU in percent: (method, input) -> {class: IoU}
TABLE3 = _columns(_SHAPENET, _INPUT_KEYS, [
    (99.1, 99.0, 98.1, 99.4, 99.5, 99.3, 98.8, 99.5),  # background
    (79.8, 80.8, 76.8, 81.3, 84.8, 86.1, 83.1, 84.5),  # bottle
    (64.5, 83.7, 53.2, 67.1, 65.2, 84.6, 81.1, 66.9),  # can
    (81.3, 85.3, 87.4, 83.1, 84.6, 87.9, 91.1, 83.6),  # cap
    (90.2, 88.9, 91.3, 91.3, 91.2, 90.6, 91.6, 92.4),  # keyboard
    (87.7, 90.7, 90.8, 92.2, 91.2, 92.8, 93.9, 93.2),  # monitor
    (68.9, 84.9, 66.4, 70.7, 70.5, 85.0, 81.2, 70.6),  # mug
    (94.9, 93.7, 91.5, 96.0, 95.8, 95.1, 94.2, 96.3),  # table
], (83.3, 88.4, 82.0, 85.1, 85.3, 90.2, 89.4, 85.9))

# Table 2 (RGB-D Scenes), pixel IoU in percent: (method, input) -> {class: IoU}
TABLE2 = _columns(_RGBD, _INPUT_KEYS, [
    (96.1, 97.0, 95.4, 97.8, 97.6, 98.4, 98.4, 98.7),  # background
    (97.0, 94.8, 86.5, 89.8, 92.7, 89.8, 91.8, 93.1),  # bowl
    (79.0, 86.7, 86.7, 82.7, 84.4, 88.9, 90.5, 87.0),  # cap
    (87.5, 88.1, 58.3, 88.5, 88.3, 90.6, 90.3, 94.2),  # cereal box
    (75.7, 81.9, 83.1, 82.2, 86.3, 83.1, 86.3, 89.4),  # coffee mug
    (95.2, 87.2, 83.7, 96.3, 97.3, 91.8, 91.7, 97.8),  # coffee table
    (71.6, 79.0, 74.8, 82.4, 77.0, 84.2, 84.5, 87.5),  # office chair
    (82.9, 84.4, 85.7, 86.1, 88.7, 89.9, 88.1, 90.7),  # soda can
    (92.9, 94.2, 92.6, 96.1, 95.6, 95.6, 96.1, 97.9),  # sofa
    (89.8, 69.6, 68.8, 92.7, 92.8, 81.0, 81.1, 94.5),  # table
], (85.8, 85.3, 81.5, 89.4, 90.1, 89.3, 89.9, 93.1))

# Table 1 (RGB-D Scenes, RGB input), pixel IoU in percent: model -> {class: IoU} ("Sofa Can" in the paper's
# table is the soda can)
TABLE1 = _columns(_RGBD, ["fcn8s", "fcn", "gru", "darnn"], [
    (94.3, 96.1, 96.8, 97.6), (78.6, 87.0, 86.4, 92.7), (61.2, 79.0, 82.0, 84.4), (80.4, 87.5, 87.5, 88.3),
    (62.7, 75.7, 76.1, 86.3), (93.6, 95.2, 96.0, 97.3), (67.3, 71.6, 72.7, 77.0), (73.5, 82.9, 81.9, 88.7),
    (90.8, 92.9, 93.5, 95.6), (84.2, 89.8, 90.8, 92.8),
], (78.7, 85.8, 86.4, 90.1))
TABLE1_MEAN = {k: v["mean"] for k, v in TABLE1.items()}

# Table 4 (RGB-D Scenes, two-fold cross-validation over the 14 videos): DA-RNN RGB-D 3D point
# precision / recall in percent, per class and mean
TABLE4 = {c: pr for c, pr in zip(_RGBD, [(94.7, 96.4), (95.3, 91.0), (93.5, 91.1), (98.0, 93.5), (90.5, 86.3),
                                          (93.8, 97.3), (96.0, 96.2), (92.0, 83.4), (99.6, 91.3), (98.2, 97.2)])}
TABLE4_MEAN = {"precision": 95.2, "recall": 92.4}

# "The overall labeling and reconstruction process runs at 5fps" (on a GPU)
SYSTEM_FPS = 5.0


def inputs_table(protocol: str) -> tuple[str, dict]:
    """The paper's table of FCN and DA-RNN by input for a protocol: ("Table 2" or "Table 3", its numbers)."""
    return ("Table 2", TABLE2) if protocol == "rgbd-scenes" else ("Table 3", TABLE3)
