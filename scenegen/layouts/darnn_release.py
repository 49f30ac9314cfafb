"""What the DA-RNN authors' two released layouts share (their TensorFlow code, ``lib/datasets``): frame lists
``train.txt`` / ``val.txt`` of ``scene/frame`` lines beside ``data/<scene>/`` folders of PNGs and one
``meta.mat`` per frame (``intrinsic_matrix`` 3x3, ``factor_depth``: metres = raw / factor_depth,
``rotation_translation_matrix`` 3x4 world-to-camera). ``train.txt`` is the train split; ``val.txt`` is
what the authors test on (the paper's test split), read here as ``test``."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import format as fmt
from ..dataset import Dataset, DatasetError, Scene
from .common import decode_palette, read_sidecar, require_poses, same_classes, write_sidecar, write_text

LISTS = {"train": "train.txt", "test": "val.txt"}
META_KEYS = ("intrinsic_matrix", "factor_depth", "rotation_translation_matrix")
WRITE_FACTOR_DEPTH = 10000.0  # what the writer stores (the native layout's 0.1 mm, exactly)


@dataclass(frozen=True)
class Release:
    """One of the two layouts, and its adapter (``scenegen.layouts``' interface): file names
    ``<frame><sep><kind>.png`` and ``<frame><sep>meta.mat``."""

    name: str
    sep: str  # "-" (RGB-D Scene) or "_" (ShapeNet Scene)
    color: str  # "color" or "rgba"
    digits: int  # frame number width
    classes: list[dict]

    OPTIONS = ()  # meta.mat carries the intrinsics and the depth unit

    @property
    def NAME(self) -> str:  # noqa: N802 - the adapter interface's name
        return self.name

    @property
    def NEEDS(self) -> str:  # noqa: N802
        f = "0" * self.digits
        return (f"train.txt or val.txt listing scene/frame, and data/<scene>/{f}{self.sep}{self.color}.png, "
                f"{self.sep}depth.png, {self.sep}label.png, {self.sep}meta.mat")

    def open(self, root: Path, spec) -> ReleaseDataset:
        return ReleaseDataset(root, self)

    def write_scene(self, ds: Dataset, scene: Scene, out: Path, progress: bool = False) -> None:
        write_scene(self, ds, scene, out, progress)

    def finish(self, ds: Dataset, out: Path) -> list[str]:
        return finish(self, ds, out)

    def file(self, root: Path, scene: str, frame: str, kind: str) -> Path:
        return root / "data" / scene / f"{frame}{self.sep}{kind}"

    def detect(self, root: Path) -> bool:
        if not (root / "data").is_dir():
            return False
        for lst in LISTS.values():
            first = _first_line(root / lst)
            if first and "/" in first:
                scene, frame = first.split("/", 1)
                return self.file(root, scene, frame, "meta.mat").is_file()
        return False


def _first_line(path: Path) -> str | None:
    if not path.is_file():
        return None
    with open(path) as f:
        for line in f:
            if line.strip():
                return line.strip()
    return None


def read_meta(path: Path) -> dict:
    """A frame's meta.mat as {key: array}; DatasetError naming the file and the keys it lacks."""
    import scipy.io

    if not path.is_file():
        raise DatasetError(f"{path}: listed but missing")
    try:
        m = scipy.io.loadmat(str(path))
    except Exception as e:  # scipy raises several kinds on a foreign or torn file
        raise DatasetError(f"{path}: not a readable .mat file ({e})") from None
    missing = [k for k in META_KEYS if k not in m]
    if missing:
        raise DatasetError(f"{path} lacks {', '.join(missing)} (it has {', '.join(k for k in m if not k.startswith('__'))})")
    K, RT = np.asarray(m["intrinsic_matrix"], np.float64), np.asarray(m["rotation_translation_matrix"], np.float64)
    factor = np.asarray(m["factor_depth"], np.float64).reshape(-1)
    if K.shape != (3, 3) or RT.shape != (3, 4) or factor.size != 1 or not factor[0] > 0:
        raise DatasetError(f"{path}: intrinsic_matrix {K.shape}, rotation_translation_matrix {RT.shape} and "
                           f"factor_depth {factor.tolist()} must be 3x3, 3x4 and one positive number")
    return {"K": K, "RT": RT, "factor": float(factor[0])}


class ReleaseScene(Scene):
    def __init__(self, ds: ReleaseDataset, name: str, frames: list[str]):
        self.ds, self.name, self.frames = ds, name, frames
        self.split = next((k for k, v in ds.splits.items() if name in v), "none")
        self._meta: list[dict] | None = None
        self._poses: np.ndarray | None = None
        self.stamps = None

    def __len__(self) -> int:
        return len(self.frames)

    def meta(self, index: int) -> dict:
        if self._meta is None:  # every frame's pose: read once, when first needed
            self._meta = [read_meta(self.ds.release.file(self.ds.root, self.name, f, "meta.mat")) for f in self.frames]
        return self._meta[index]

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) camera to world: the inverse of each frame's world-to-camera matrix."""
        if self._poses is None:
            out = np.tile(np.eye(4), (len(self), 1, 1))
            for i in range(len(self)):
                out[i, :3] = self.meta(i)["RT"]
            self._poses = np.linalg.inv(out)
        return self._poses

    def _png(self, index: int, kind: str) -> np.ndarray:
        self._check_index(index)
        path = self.ds.release.file(self.ds.root, self.name, self.frames[index], f"{kind}.png")
        if not path.is_file():
            raise DatasetError(f"{path}: listed but missing")
        return fmt.read_png(path)

    def color(self, index: int) -> np.ndarray:
        c = self._png(index, self.ds.release.color)
        return np.ascontiguousarray(c[..., :3]) if c.ndim == 3 else np.repeat(c[..., None], 3, 2)

    def depth(self, index: int) -> np.ndarray:
        d = self._png(index, "depth")
        if d.ndim != 2:
            raise DatasetError(f"{self.name}/{self.frames[index]}: depth must be one channel, got {d.shape}")
        return (d / self.meta(index)["factor"]).astype(np.float32)

    def label(self, index: int) -> np.ndarray:
        raw = self._png(index, "label")
        if raw.ndim == 3:
            path = self.ds.release.file(self.ds.root, self.name, self.frames[index], "label.png")
            return decode_palette(raw[..., :3], [c["color"] for c in self.ds.classes], path)
        return raw.astype(np.uint8)


class ReleaseDataset(Dataset):
    passes = ("color", "depth", "label")

    def __init__(self, root: Path, release: Release):
        self.root, self.release, self.layout = root, release, release.name
        side = read_sidecar(root)
        self.classes = side["classes"] if side else release.classes
        lists: dict[str, dict[str, list[str]]] = {}
        for split, name in LISTS.items():
            path = root / name
            if not path.is_file():
                continue
            per_scene: dict[str, list[str]] = {}
            for n, line in enumerate(path.read_text().splitlines(), 1):
                line = line.strip()
                if not line:
                    continue
                if "/" not in line:
                    raise DatasetError(f"{path} line {n}: {line!r} is not scene/frame")
                scene, frame = line.split("/", 1)
                per_scene.setdefault(scene, []).append(frame)
            lists[split] = per_scene
        if not lists:
            raise DatasetError(f"{root}: no train.txt or val.txt listing scene/frame")
        self._frames = {s: sorted(f, key=lambda x: (len(x), x)) for per in lists.values() for s, f in per.items()}
        self.splits = {split: sorted(per) for split, per in lists.items()}
        both = set(self.splits.get("train", [])) & set(self.splits.get("test", []))
        if both:
            raise DatasetError(f"{root}: scene {sorted(both)[0]} is in both train.txt and val.txt")
        first_scene = next(iter(self._frames))
        meta = read_meta(release.file(root, first_scene, self._frames[first_scene][0], "meta.mat"))
        self.K = meta["K"]
        self.height, self.width = fmt.read_png(release.file(root, first_scene, self._frames[first_scene][0],
                                                            f"{release.color}.png")).shape[:2]
        self.source = {"layout": release.name, "root": str(root),
                       "classes": "scenegen.json" if side else release.name, "splits": "train.txt, val.txt (test)"}

    def scene(self, name: str) -> ReleaseScene:
        self.require_scene(name)
        return ReleaseScene(self, name, self._frames[name])

    def validate_scene(self, scene: ReleaseScene, pixels: bool, notes: list[str]) -> list[str]:
        problems = []
        for i, f in enumerate(scene.frames):
            for kind in (self.release.color, "depth", "label"):
                if not self.release.file(self.root, scene.name, f, f"{kind}.png").is_file():
                    problems.append(f"{scene.name}/{f}: {kind}.png listed but missing")
            try:
                if not np.allclose(scene.meta(i)["K"], self.K):
                    problems.append(f"{scene.name}/{f}: intrinsic_matrix differs from the first frame's")
            except DatasetError as e:
                problems.append(str(e))
                break
        return problems


def write_scene(release: Release, ds: Dataset, scene: Scene, out: Path, progress: bool = False) -> None:
    """data/<scene>/ with every frame's colour, depth (factor 10000), label and meta.mat, as the authors' code reads."""
    import scipy.io
    from tqdm import tqdm

    if not ds.has_labels:
        raise DatasetError(f"{release.name} needs label images; this {ds.layout} dataset has no labels")
    require_poses(scene, release.name)
    folder = out / "data" / scene.name
    folder.mkdir(parents=True, exist_ok=True)
    digits = max(release.digits, len(str(len(scene) - 1)))
    for i in tqdm(range(len(scene)), desc=f"{release.name} {scene.name}", disable=not progress, leave=False):
        f = scene.frame(i)
        frame = f"{i:0{digits}d}"
        colour = f.color
        if release.color == "rgba":  # alpha 0 where nothing was rendered (no depth), as the authors' renders
            colour = np.concatenate([f.color, np.where(f.depth > 0, 255, 0).astype(np.uint8)[..., None]], 2)
        fmt.write_png(release.file(out, scene.name, frame, f"{release.color}.png"), colour)
        q = np.rint(np.asarray(f.depth, np.float64) * WRITE_FACTOR_DEPTH)
        fmt.write_png(release.file(out, scene.name, frame, "depth.png"),
                      np.where((q > 0) & (q <= 65535), q, 0).astype(np.uint16))
        fmt.write_png(release.file(out, scene.name, frame, "label.png"), f.label)
        meta = release.file(out, scene.name, frame, "meta.mat")
        tmp = meta.with_name(f".{meta.name}.tmp-{os.getpid()}.mat")
        scipy.io.savemat(str(tmp), {"intrinsic_matrix": ds.K, "factor_depth": np.array([[WRITE_FACTOR_DEPTH]]),
                                    "rotation_translation_matrix": np.linalg.inv(f.pose)[:3]})
        os.replace(tmp, meta)


def finish(release: Release, ds: Dataset, out: Path) -> list[str]:
    """train.txt and val.txt (the test split), and the side file when the classes are not the layout's."""
    notes = []
    digits = {n: max(release.digits, len(str(len(ds.scene(n)) - 1))) for n in ds.scene_names()}
    for split, name in LISTS.items():
        lines = [f"{s}/{i:0{digits[s]}d}" for s in ds.splits.get(split, []) for i in range(len(ds.scene(s)))]
        write_text(out / name, "".join(line + "\n" for line in lines))
    others = sorted(set(ds.splits) - set(LISTS))
    if others:
        notes.append(f"split(s) {', '.join(others)} have no list in {release.name} (train.txt, val.txt): their scenes "
                     f"are in data/ but not listed")
    write_sidecar(out, ds)
    if not same_classes(ds.classes, release.classes):
        notes.append(f"the classes ({', '.join(c['name'] for c in ds.classes)}) are not {release.name}'s: they are in "
                     f"scenegen.json, which this toolkit reads; the authors' code has the layout's own")
    return notes
