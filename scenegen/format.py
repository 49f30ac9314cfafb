"""The on-disk dataset format: the one module both the writer and the reader follow.

::

    OUT/dataset.json                         header (see ``dataset_header``)
    OUT/scenes/scene_0000/scene.json         objects, lights, frames (see ``scene_record``)
    OUT/scenes/scene_0000/scene.usda         the scene as a USD stage (see ``scenegen.usd``)
    OUT/scenes/scene_0000/color/000000.png   8-bit RGB
    OUT/scenes/scene_0000/depth/000000.png   uint16 depth, metres x DEPTH_SCALE, 0 = no surface
    OUT/scenes/scene_0000/label/000000.png   uint8 class id (0 = background, 255 = no label)
    OUT/scenes/scene_0000/instance/000000.png  uint8 instance id (0 = none)
    OUT/scenes/scene_0000/depth_clean/000000.png  with --depth-noise and --keep-clean-depth: the clean depth

Rendered datasets hold all four passes; a dataset converted from another layout (``scenegen convert``)
holds those its source had (``passes`` in dataset.json) and says where it came from (``source``).

Poses are 4x4 row-major nested lists: objects object-to-world (applied to
vertices already multiplied by ``scale``), frames camera-to-world in OpenCV
axes (x right, y down, z forward). World is Z-up, metres.
"""
from __future__ import annotations

import json
import os
import socket
import struct
import zlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from isal import isal_zlib


from .classes import classes
from .errors import UserError

FORMAT_NAME = "scenegen/shapenet-scene"
# 2: passes may be a subset (converted data without instances or labels), label 255 = no label, frames may
# carry a time stamp, and "source" records the layout a converted dataset came from. 1 is read as well.
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
UNLABELLED = 255  # label value of a pixel without a label (scenegen.dataset.IGNORE)
DEPTH_SCALE = 10000  # depth PNG units per metre (0.1 mm)
MAX_DEPTH = 65535 / DEPTH_SCALE  # deeper surfaces are stored as 0

DATASET_FILE = "dataset.json"
CLEAN_DEPTH = "depth_clean"  # with sensor noise and --keep-clean-depth: the rendered depth, beside the noisy one
SCENE_FILE = "scene.json"
USD_FILE = "scene.usda"  # the same scene as a USD stage (scenegen.usd)
SCENES_DIR = "scenes"
#: pass name -> (numpy dtype, channels)
PASSES: dict[str, tuple[type, int]] = {
    "color": (np.uint8, 3),
    "depth": (np.uint16, 1),
    "label": (np.uint8, 1),
    "instance": (np.uint8, 1),
}


def scene_dir(root: Path, name: str) -> Path:
    return Path(root) / SCENES_DIR / name


def frame_file(scene_path: Path, pass_name: str, index: int) -> Path:
    return Path(scene_path) / pass_name / f"{index:06d}.png"


def encode_depth(depth: np.ndarray) -> np.ndarray:
    """(H, W) float metres -> (H, W) uint16 in 1/DEPTH_SCALE m; missing or beyond MAX_DEPTH -> 0."""
    q = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0) * DEPTH_SCALE
    np.rint(q, out=q)
    q[(q < 0) | (q > 65535)] = 0
    return q.astype(np.uint16)


def decode_depth(raw: np.ndarray) -> np.ndarray:
    """(H, W) uint16 -> (H, W) float32 metres (0 = none)."""
    return raw.astype(np.float32) / DEPTH_SCALE


_PNG_COLOR_TYPE = {1: 0, 3: 2, 4: 6}  # channels -> grey, RGB, RGBA


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


#: deflate implementations for the PNG stream: ISA-L's (levels 0-3; what `scenegen render` writes) and zlib's (0-9)
DEFLATE = {"isal": (isal_zlib.compress, range(0, 4)), "zlib": (zlib.compress, range(0, 10))}


def encode_png(image: np.ndarray, compression: int = 1, deflate: str = "isal") -> bytes:
    """PNG bytes of a (H, W) or (H, W, C) uint8/uint16 image.

    Every row uses PNG's "Up" filter, computed in numpy, and one deflate stream, by default Intel's ISA-L
    (``isal``) at level ``compression``: on 640x480 frames 4-5x faster than zlib at level 1 with files a
    few percent smaller (noisy depth's high-entropy bytes took zlib 9 ms a frame), and zlib's at about twice
    Pillow's speed. Both are deterministic: the same image and settings give the same bytes.
    """
    a = np.asarray(image)
    if a.dtype not in (np.uint8, np.uint16) or a.ndim not in (2, 3):
        raise ValueError(f"encode_png: need a (H, W[, C]) uint8 or uint16 image, got {a.dtype}{a.shape}")
    if deflate not in DEFLATE or compression not in DEFLATE[deflate][1]:
        raise ValueError(f"encode_png: deflate {deflate!r} at level {compression} is not one of "
                         + ", ".join(f"{k} {r.start}-{r.stop - 1}" for k, (_, r) in DEFLATE.items()))
    h, w = a.shape[:2]
    channels = 1 if a.ndim == 2 else a.shape[2]
    if channels not in _PNG_COLOR_TYPE:
        raise ValueError(f"encode_png: {channels} channels are not supported")
    raw = (a.astype(">u2") if a.dtype == np.uint16 else a).reshape(h, -1).view(np.uint8)
    rows = np.empty((h, raw.shape[1] + 1), dtype=np.uint8)
    rows[:, 0] = 2  # filter type Up: each byte minus the byte above it, modulo 256
    rows[0, 1:] = raw[0]
    np.subtract(raw[1:], raw[:-1], out=rows[1:, 1:])
    header = struct.pack(">IIBBBBB", w, h, 8 * a.dtype.itemsize, _PNG_COLOR_TYPE[channels], 0, 0, 0)
    return b"".join([b"\x89PNG\r\n\x1a\n", _png_chunk(b"IHDR", header),
                     _png_chunk(b"IDAT", DEFLATE[deflate][0](rows, compression)), _png_chunk(b"IEND", b"")])


def write_png(path: Path, image: np.ndarray, compression: int = 1) -> None:
    with open(path, "wb") as f:
        f.write(encode_png(image, compression))


cv2.setNumThreads(0)  # frames are small: OpenCV's own thread pool would only contend with torch's and the workers'


class UnreadableImage(UserError, ValueError):
    """A dataset image that is missing, truncated or corrupt."""


def read_png(path: Path) -> np.ndarray:
    """(H, W) uint8/uint16 or (H, W, 3) uint8 RGB, exactly as stored (OpenCV, ``IMREAD_UNCHANGED``).

    Raises UnreadableImage naming the file when it is missing, truncated or not a PNG.
    """
    path = Path(path)
    if not path.is_file():
        raise UnreadableImage(f"{path}: no such image")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise UnreadableImage(f"{path}: not a readable PNG (truncated or corrupt); render the scene again")
    if image.ndim == 3:  # OpenCV orders colour channels BGR
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB if image.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    return image


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to a temporary name beside ``path`` and rename it into place."""
    path = Path(path)
    # host and pid: shards on several machines may write the same file in a shared folder
    tmp = path.with_name(f".{path.name}.tmp-{socket.gethostname()}-{os.getpid()}")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, sort_keys=False)
        f.write("\n")
    os.replace(tmp, path)


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


def _matrix(m: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(m)]


def dataset_header(config: dict, assets: dict, K: np.ndarray, splits: dict[str, list[str]]) -> dict:
    """The content of dataset.json; ``config`` is ``GeneratorConfig.to_dict()``, ``assets`` a
    ``Selection.to_dict()`` (per class: source, root, train, test and, with val scenes, val model ids;
    skipped files), ``splits`` {train, test[, val]: scene names}."""
    render = config["render"]
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "classes": [{"id": c.id, "name": c.name, "color": list(c.color), "size": c.size, "synset": c.synset}
                    for c in classes(config.get("protocol", "shapenet-scene"))],
        "image_size": {"width": render["width"], "height": render["height"]},
        "intrinsics": _matrix(K),
        "depth_scale": DEPTH_SCALE,
        "passes": list(PASSES),
        "splits": {k: list(v) for k, v in splits.items()},
        "seed": config["seed"],
        "config": config,
        "assets": assets,
        "depth_noise": {"model": render.get("depth_noise", "none"),
                        "constants": noise_constants(render.get("depth_noise", "none")),
                        "clean_depth": CLEAN_DEPTH if render.get("keep_clean_depth") and
                        render.get("depth_noise", "none") != "none" else None},
    }


def noise_constants(model: str) -> dict:
    from .noise import CONSTANTS

    return CONSTANTS[model]


def converted_header(classes: list[dict], K: np.ndarray, width: int, height: int, splits: dict, passes: tuple,
                     source: dict) -> dict:
    """dataset.json of a dataset converted from another layout (``scenegen convert --to native``): no recipe
    or assets, ``source`` says where it came from."""
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "classes": [{"id": int(c["id"]), "name": c["name"], "color": [int(v) for v in c["color"]]} for c in classes],
        "image_size": {"width": int(width), "height": int(height)},
        "intrinsics": _matrix(K),
        "depth_scale": DEPTH_SCALE,
        "passes": list(passes),
        "splits": {k: list(v) for k, v in splits.items()},
        "source": source,
    }


def frame_record(index: int, pose: np.ndarray, stamp: float | None = None) -> dict:
    """One entry of scene.json's ``frames``: index, pose (camera to world; NaN rows where unknown are
    written as null) and, for video with time stamps, ``stamp`` in seconds."""
    rec = {"index": index, "pose": [[None if v != v else v for v in row] for row in _matrix(pose)]}
    if stamp is not None:
        rec["stamp"] = float(stamp)
    return rec


def scene_record(spec) -> dict:
    """The content of scene.json for a ``compose.SceneSpec``."""
    return {
        "name": f"scene_{spec.index:04d}",
        "split": spec.split,
        "objects": [
            {
                "instance_id": o.instance_id,
                "class_id": o.class_id,
                "class_name": o.class_name,
                "source": o.asset.source,
                "model_id": o.asset.model_id,
                "scale": float(o.scale),
                "pose": _matrix(o.pose),
            }
            for o in spec.objects
        ],
        "lights": {
            "ambient": spec.ambient,
            "background": list(spec.background),
            "point": [
                {"position": [float(v) for v in l.position], "energy": l.energy, "intensity": l.intensity,
                 "color": list(l.color)}
                for l in spec.lights
            ],
        },
        "look_at": [float(v) for v in spec.target],
        "frames": [{"index": i, "pose": _matrix(p)} for i, p in enumerate(spec.camera_poses)],
    }
