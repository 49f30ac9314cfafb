"""What the layout adapters share: the exporter's side file, quaternion poses, class lists and palettes."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .. import format as fmt
from ..dataset import Dataset, DatasetError

#: Written by ``scenegen convert`` beside a public layout's files, for what that layout cannot say itself
#: (the source's classes when they are not the layout's, its splits, its intrinsics). Public releases have
#: none; readers use it when it is there and say so in ``Dataset.source``.
SIDECAR = "scenegen.json"


def read_sidecar(root: Path) -> dict | None:
    path = Path(root) / SIDECAR
    if not path.is_file():
        return None
    try:
        return fmt.read_json(path)
    except ValueError as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from None


def write_sidecar(root: Path, ds: Dataset, splits: dict | None = None, **extra) -> None:
    """The side file for ``ds`` written into ``root`` (``splits``: when the layout renamed the scenes)."""
    fmt.write_json_atomic(Path(root) / SIDECAR, {
        "written_by": "scenegen convert", "classes": ds.classes, "splits": splits or ds.splits,
        "intrinsics": [float(ds.K[0, 0]), float(ds.K[1, 1]), float(ds.K[0, 2]), float(ds.K[1, 2])],
        "image_size": [int(ds.width), int(ds.height)], "source": ds.source, **extra})


def class_list(names: tuple[str, ...], colours: list[tuple[int, int, int]]) -> list[dict]:
    return [{"id": i, "name": n, "color": list(c)} for i, (n, c) in enumerate(zip(names, colours))]


ALIASES = {"tvmonitor": "monitor"}  # the authors' ShapeNet Scene name for the native monitor


def same_classes(a: list[dict], b: list[dict]) -> bool:
    """The same classes in the same order (ids are list indices), names compared through ALIASES."""
    names = lambda cs: [ALIASES.get(c["name"], c["name"]) for c in cs]  # noqa: E731
    return names(a) == names(b)


def pose_from_quaternion(q: np.ndarray, t: np.ndarray, order: str) -> np.ndarray:
    """(4, 4) from a quaternion (4,) in ``order`` "wxyz" or "xyzw" and a translation (3,)."""
    xyzw = np.asarray(q, dtype=np.float64)[[1, 2, 3, 0]] if order == "wxyz" else np.asarray(q, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(xyzw).as_matrix()
    T[:3, 3] = t
    return T


def poses_from_quaternions(rows: np.ndarray, order: str, q_first: bool) -> np.ndarray:
    """(N, 4, 4) from (N, 7) rows: quaternion then translation (``q_first``) or translation then quaternion."""
    q, t = (rows[:, :4], rows[:, 4:7]) if q_first else (rows[:, 3:7], rows[:, :3])
    xyzw = q[:, [1, 2, 3, 0]] if order == "wxyz" else q
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    if len(rows):
        norms = np.linalg.norm(xyzw, axis=1)
        if not np.all(np.abs(norms - 1) < 1e-2):
            bad = int(np.argmax(np.abs(norms - 1)))
            raise DatasetError(f"pose {bad}: quaternion of norm {norms[bad]:.4f}, not a unit quaternion")
        out[:, :3, :3] = Rotation.from_quat(xyzw).as_matrix()
    out[:, :3, 3] = t
    return out


def quaternion_rows(poses: np.ndarray, order: str) -> np.ndarray:
    """(N, 4) quaternions of poses (N, 4, 4) in ``order`` "wxyz" or "xyzw" (w >= 0)."""
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x y z w
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q[:, [3, 0, 1, 2]] if order == "wxyz" else q


def decode_palette(image: np.ndarray, colours: list, path: Path) -> np.ndarray:
    """A colour-coded label image (H, W, 3) RGB as class indices (H, W) uint8 (the authors' code accepts
    both forms); DatasetError naming the file for a colour that is no class's."""
    code = (image[..., 0].astype(np.int64) << 16) | (image[..., 1].astype(np.int64) << 8) | image[..., 2]
    out = np.full(code.shape, 255, dtype=np.uint8)
    for i, c in enumerate(colours):
        out[code == ((c[0] << 16) | (c[1] << 8) | c[2])] = i
    if (out == 255).any():
        bad = image[out == 255][0]
        raise DatasetError(f"{path}: label colour {tuple(int(v) for v in bad)} is no class's colour")
    return out


def require_poses(scene, layout: str) -> None:
    """Public layouts with one pose per frame cannot hold a frame without one."""
    if not np.isfinite(scene.poses).all():
        missing = int((~np.isfinite(scene.poses).all(axis=(1, 2))).sum())
        raise DatasetError(f"{scene.name}: {missing} frames have no pose; {layout} needs one per frame")


def write_text(path: Path, text: str) -> None:
    """A text file written to a temporary name beside ``path``, then renamed into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
