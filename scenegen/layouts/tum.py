"""One TUM RGB-D benchmark sequence (Sturm et al., IROS 2012), read in place and written.

::

    ROOT/rgb.txt           "# ..." comments, then "timestamp path" per colour image
    ROOT/depth.txt         the same for depth images (uint16 PNG, 5000 units per metre, 0 = none)
    ROOT/groundtruth.txt   "timestamp tx ty tz qx qy qz qw" (x y z w), the colour camera in the mocap world

Frames are the colour/depth pairs the benchmark's associate script makes: every pair of stamps less than
0.02 s apart is a candidate, taken greedily by smallest difference, each stamp once, ordered by colour
stamp. A frame's reference pose is interpolated between the ground-truth samples around its stamp (linear
in position, spherical in rotation), NaN where ground truth does not cover it (before its first stamp,
after its last, or across a gap of more than 0.1 s). No labels. The scene is named after the folder.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .. import format as fmt
from ..dataset import Dataset, DatasetError, Scene
from ..geometry import intrinsics_matrix
from .common import poses_from_quaternions, quaternion_rows, read_sidecar, write_sidecar, write_text

NAME = "tum"
NEEDS = "rgb.txt and depth.txt (timestamp path per line), optionally groundtruth.txt"
OPTIONS = ("--intrinsics", "--depth-scale")
DEPTH_SCALE = 5000.0
MAX_DIFFERENCE = 0.02  # seconds: colour and depth stamps of one frame (associate.py's default)
MAX_GT_GAP = 0.1  # seconds: ground truth interpolated across at most this gap
#: the benchmark's calibrated colour cameras, by sequence family (fr1's distortion is not modelled here)
INTRINSICS = {"1": (517.3, 516.5, 318.6, 255.3), "2": (520.9, 521.0, 325.1, 249.7), "3": (535.4, 539.2, 320.1, 247.6)}
FAMILY = re.compile(r"(?:freiburg|fr)([123])(?![0-9])", re.IGNORECASE)


def detect(root: Path) -> bool:
    return (root / "rgb.txt").is_file() and (root / "depth.txt").is_file()


def read_list(path: Path) -> list[tuple[float, str]]:
    """(stamp, rest of the line) of a TUM list file, comments skipped."""
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(maxsplit=1)
        try:
            out.append((float(parts[0]), parts[1] if len(parts) > 1 else ""))
        except ValueError:
            raise DatasetError(f"{path} line {n}: {line!r} does not start with a time stamp") from None
    return out


def associate(first: list[float], second: list[float], max_difference: float = MAX_DIFFERENCE,
              offset: float = 0.0) -> list[tuple[int, int]]:
    """Index pairs (i, j) of stamps first[i], second[j] + offset less than ``max_difference`` apart, taken
    greedily by smallest difference with each stamp used once (the TUM benchmark's associate.py), sorted by i."""
    a = np.asarray(first, dtype=np.float64)
    b = np.asarray(second, dtype=np.float64) + offset
    order = np.argsort(b)
    bs = b[order]
    cands = []
    for i, t in enumerate(a):  # only the neighbours within the window: O(n log n), not every pair
        lo, hi = np.searchsorted(bs, t - max_difference, "left"), np.searchsorted(bs, t + max_difference, "right")
        for k in range(lo, hi):
            d = abs(t - bs[k])
            if d < max_difference:
                cands.append((d, i, int(order[k])))
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def interpolate_poses(gt_stamps: np.ndarray, gt_poses: np.ndarray, stamps: np.ndarray,
                      max_gap: float = MAX_GT_GAP) -> np.ndarray:
    """Poses (N, 4, 4) at ``stamps`` (N,) from ground truth (M,) stamps and (M, 4, 4) poses: translation
    linear, rotation slerp between the samples around each stamp; NaN where they are more than ``max_gap``
    apart or the stamp is outside them (a stamp equal to a sample takes it)."""
    out = np.full((len(stamps), 4, 4), np.nan)
    if len(gt_stamps) == 0:
        return out
    order = np.argsort(gt_stamps)
    ts, ps = gt_stamps[order], gt_poses[order]
    rot = Rotation.from_matrix(ps[:, :3, :3])
    for n, t in enumerate(stamps):
        j = int(np.searchsorted(ts, t, "left"))
        if j < len(ts) and ts[j] == t:
            out[n] = ps[j]
            continue
        if j == 0 or j == len(ts) or ts[j] - ts[j - 1] > max_gap:
            continue
        a = (t - ts[j - 1]) / (ts[j] - ts[j - 1])
        out[n] = np.eye(4)
        out[n, :3, :3] = Slerp([0.0, 1.0], rot[[j - 1, j]])([a]).as_matrix()[0]
        out[n, :3, 3] = (1 - a) * ps[j - 1, :3, 3] + a * ps[j, :3, 3]
    return out


class TumScene(Scene):
    def __init__(self, ds: TumDataset):
        self.ds, self.name, self.split = ds, ds.name, "test"
        self.poses, self.stamps = ds.poses, ds.stamps

    @property
    def has_labels(self) -> bool:
        return False

    def color(self, index: int) -> np.ndarray:
        self._check_index(index)
        c = fmt.read_png(self.ds.root / self.ds.files[index][0])
        return np.ascontiguousarray(c[..., :3]) if c.ndim == 3 else np.repeat(c[..., None], 3, 2)

    def depth(self, index: int) -> np.ndarray:
        self._check_index(index)
        d = fmt.read_png(self.ds.root / self.ds.files[index][1])
        if d.ndim != 2 or d.dtype != np.uint16:
            raise DatasetError(f"{self.ds.root / self.ds.files[index][1]}: depth must be one uint16 channel, got "
                               f"{d.dtype}{d.shape}")
        return (d / self.ds.depth_scale).astype(np.float32)


class TumDataset(Dataset):
    layout = NAME
    passes = ("color", "depth")
    classes: list[dict] = []

    def __init__(self, root: Path, spec):
        self.root = root
        side = read_sidecar(root)
        # the folder's name; a sequence scenegen convert wrote keeps its source scene's name (in scenegen.json)
        named = (side or {}).get("splits", {}).get("test", [])
        self.name = named[0] if len(named) == 1 else root.resolve().name
        rgb, depth = read_list(root / "rgb.txt"), read_list(root / "depth.txt")
        pairs = associate([t for t, _ in rgb], [t for t, _ in depth])
        if not pairs:
            raise DatasetError(f"{root}: no colour and depth stamps of rgb.txt and depth.txt are within "
                               f"{MAX_DIFFERENCE} s of each other: no frame associates")
        self.stamps = np.asarray([rgb[i][0] for i, _ in pairs])
        self.files = [(rgb[i][1], depth[j][1]) for i, j in pairs]
        gt_path = root / "groundtruth.txt"
        self.has_groundtruth = gt_path.is_file()
        if self.has_groundtruth:
            gt = read_list(gt_path)
            try:
                rows = np.asarray([[t, *map(float, rest.split())] for t, rest in gt], dtype=np.float64)
            except ValueError:
                raise DatasetError(f"{gt_path}: lines are not timestamp tx ty tz qx qy qz qw") from None
            if rows.ndim != 2 or rows.shape[1] != 8:
                raise DatasetError(f"{gt_path}: lines are not 8 numbers (timestamp tx ty tz qx qy qz qw)")
            if len(rows) < len(pairs):
                raise DatasetError(f"{gt_path} has {len(rows)} poses for {len(pairs)} frames: it is cut short")
            try:
                gt_poses = poses_from_quaternions(rows[:, 1:], "xyzw", q_first=False)
            except DatasetError as e:
                raise DatasetError(f"{gt_path}: {e}") from None
            self.poses = interpolate_poses(rows[:, 0], gt_poses, self.stamps)
        else:
            self.poses = np.full((len(pairs), 4, 4), np.nan)
        if spec.intrinsics is not None:
            k, k_from = spec.intrinsics, "--intrinsics"
        elif side and side.get("intrinsics"):
            k, k_from = tuple(side["intrinsics"]), str(root / "scenegen.json")
        else:
            m = FAMILY.search(self.name)
            if not m:
                raise DatasetError(f"{root}: cannot tell the camera (no freiburg1/2/3 or fr1/2/3 in the folder name); "
                                   f"give --intrinsics FX,FY,CX,CY (the common default is 525,525,319.5,239.5)")
            k, k_from = INTRINSICS[m.group(1)], f"the fr{m.group(1)} calibration (by the folder name)"
        self.K = intrinsics_matrix(*k)
        self.depth_scale = spec.depth_scale or (side or {}).get("depth_scale") or DEPTH_SCALE
        self.height, self.width = fmt.read_png(root / self.files[0][0]).shape[:2]
        self.splits = {"test": [self.name]}
        self.source = {"layout": NAME, "root": str(root), "intrinsics": list(k), "intrinsics_from": k_from,
                       "depth_scale": self.depth_scale, "groundtruth": self.has_groundtruth,
                       "frames_with_pose": int(np.isfinite(self.poses).all(axis=(1, 2)).sum())}

    def scene(self, name: str) -> TumScene:
        self.require_scene(name)
        return TumScene(self)

    def validate_scene(self, scene: TumScene, pixels: bool, notes: list[str]) -> list[str]:
        notes.append(f"{scene.name}: {len(scene)} frames associated, {self.source['frames_with_pose']} with a "
                     f"ground-truth pose; intrinsics from {self.source['intrinsics_from']}")
        return [f"{scene.name} frame {i}: {p} listed but missing" for i, pair in enumerate(self.files)
                for p in pair if not (self.root / p).is_file()]


def open(root: Path, spec) -> TumDataset:  # noqa: A001 - the layout interface's name
    return TumDataset(root, spec)


FRAME_RATE = 30.0  # stamps given to frames of a source without any


def write_scene(ds: Dataset, scene: Scene, out: Path, progress: bool = False) -> None:
    """One sequence folder per scene: OUT itself for a one-scene dataset, else OUT/<scene>."""
    from tqdm import tqdm

    folder = out if len(ds.scene_names()) == 1 else out / scene.name
    for sub in ("rgb", "depth"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    stamps = scene.stamps if scene.stamps is not None else np.arange(len(scene)) / FRAME_RATE
    rgb, depth, gt = [], [], []
    for i in tqdm(range(len(scene)), desc=f"{NAME} {scene.name}", disable=not progress, leave=False):
        f = scene.frame(i)
        name = f"{stamps[i]:.6f}.png"
        fmt.write_png(folder / "rgb" / name, f.color)
        q = np.rint(np.asarray(f.depth, np.float64) * DEPTH_SCALE)
        fmt.write_png(folder / "depth" / name, np.where((q > 0) & (q <= 65535), q, 0).astype(np.uint16))
        rgb.append(f"{stamps[i]:.6f} rgb/{name}")
        depth.append(f"{stamps[i]:.6f} depth/{name}")
    ok = np.isfinite(scene.poses).all(axis=(1, 2))
    if ok.any():
        q = quaternion_rows(scene.poses[ok], "xyzw")
        for t, p, qq in zip(stamps[ok], scene.poses[ok], q):
            gt.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*p[:3, 3], *qq)))  # stamps as the lists': equal
    head = "# written by scenegen convert\n# timestamp "
    write_text(folder / "rgb.txt", head + "filename\n" + "\n".join(rgb) + "\n")
    write_text(folder / "depth.txt", head + "filename\n" + "\n".join(depth) + "\n")
    if gt:
        write_text(folder / "groundtruth.txt", head + "tx ty tz qx qy qz qw\n" + "\n".join(gt) + "\n")
    write_sidecar(folder, ds, splits={"test": [scene.name]}, depth_scale=DEPTH_SCALE)


def finish(ds: Dataset, out: Path) -> list[str]:
    notes = [f"depth is stored at {DEPTH_SCALE:g} units per metre (the benchmark's), 0.2 mm steps"]
    if ds.has_labels:
        notes.append("TUM RGB-D has no labels: they were dropped")
    if "instance" in ds.passes:
        notes.append("TUM RGB-D has no instances: they were dropped")
    if len(ds.scene_names()) > 1:
        notes.append("one sequence folder per scene: OUT/<scene>")
    return notes

