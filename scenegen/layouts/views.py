"""Views over any dataset: its frames resampled to another size, every k-th frame of each video, train and
test exchanged, or a val split held out of train.

A preset that trains at 160x120 on 640x480 Kinect video reads it through ``Resized``; one that takes
every 5th frame of a 30 frames/s video through ``FrameStep``; one that chooses on validation videos reads
a layout without them (RGB-D Scenes v2, the authors' releases) through ``ValFromTrain``. All keep the
interface, so nothing downstream knows."""
from __future__ import annotations

import numpy as np

from ..dataset import Dataset, DatasetError, Scene


def _centre_indices(n_out: int, n_in: int) -> np.ndarray:
    """(n_out,) source index of each output pixel: the source pixel holding the output pixel's centre
    (pixel centres at integer coordinates; u_in = (u_out + 0.5) * n_in / n_out - 0.5)."""
    return np.minimum(((np.arange(n_out) + 0.5) * n_in / n_out).astype(np.int64), n_in - 1)


def scaled_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K (3, 3) of an image resampled by sx, sy (output pixels per input pixel), pixel centres at integers."""
    out = np.array(K, dtype=np.float64)
    out[0, 0], out[1, 1] = K[0, 0] * sx, K[1, 1] * sy
    out[0, 2], out[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
    return out


class _View(Dataset):
    def __init__(self, base: Dataset):
        self.base = base
        for k in ("root", "layout", "K", "width", "height", "classes", "splits", "passes"):
            setattr(self, k, getattr(base, k))
        self.source = base.source

    def scene_extent(self, name: str):
        return self.base.scene_extent(name)

    @property
    def has_reference_points(self) -> bool:
        return self.base.has_reference_points

    def reference_points(self, name: str, spacing: float = 0.005):
        return self.base.reference_points(name, spacing)

    def scene(self, name: str) -> Scene:
        raise NotImplementedError


class _SceneView(Scene):
    def __init__(self, base: Scene, indices: np.ndarray, split: str | None = None):
        self.base, self.indices = base, indices
        self.name, self.split = base.name, split or base.split
        self.poses = base.poses[indices]
        self.stamps = None if base.stamps is None else base.stamps[indices]

    @property
    def has_labels(self) -> bool:
        return self.base.has_labels


class _SteppedScene(_SceneView):
    def color(self, index):
        self._check_index(index)
        return self.base.color(int(self.indices[index]))

    def depth(self, index):
        self._check_index(index)
        return self.base.depth(int(self.indices[index]))

    def label(self, index):
        self._check_index(index)
        return self.base.label(int(self.indices[index]))

    def instance(self, index):
        self._check_index(index)
        return self.base.instance(int(self.indices[index]))


class FrameStep(_View):
    """Every ``step``-th frame of each video (frames 0, step, 2 step, ...)."""

    def __init__(self, base: Dataset, step: int):
        if step < 1:
            raise ValueError(f"frame step must be >= 1, got {step}")
        super().__init__(base)
        self.step = step

    def scene(self, name: str) -> Scene:
        s = self.base.scene(name)
        return _SteppedScene(s, np.arange(0, len(s), self.step))


class SwappedSplits(_View):
    """The train and test splits exchanged: the second fold of a two-fold cross-validation."""

    def __init__(self, base: Dataset):
        super().__init__(base)
        self.splits = {("test" if k == "train" else "train" if k == "test" else k): v for k, v in base.splits.items()}

    def scene(self, name: str) -> Scene:
        s = self.base.scene(name)
        return _SteppedScene(s, np.arange(len(s)), split=next(k for k, v in self.splits.items() if name in v))


class ValFromTrain(_View):
    """The last ``n`` training videos held out as the ``val`` split, for a dataset that has none (a real
    dataset's layout has train and test only); a dataset with a val split is left as it is."""

    def __init__(self, base: Dataset, n: int):
        super().__init__(base)
        train = list(base.splits.get("train", []))
        if "val" in base.splits or n <= 0:
            self.held_out = []
            return
        if n >= len(train):
            raise DatasetError(f"{base.root}: {n} validation videos from {len(train)} training videos would leave "
                               f"none to train on; ask for fewer")
        self.held_out = train[-n:]
        self.splits = {**{k: list(v) for k, v in base.splits.items()}, "train": train[:-n], "val": self.held_out}
        self.source = {**base.source, "val_from_train": self.held_out}

    def scene(self, name: str) -> Scene:
        s = self.base.scene(name)
        return _SteppedScene(s, np.arange(len(s)), split="val") if name in self.held_out else s


class _ResizedScene(_SceneView):
    def __init__(self, base: Scene, view: Resized):
        super().__init__(base, np.arange(len(base)))
        self.view = view

    def _nearest(self, image):
        return None if image is None else image[self.view.rows][:, self.view.cols]

    def color(self, index):
        import cv2

        return cv2.resize(self.base.color(index), (self.view.width, self.view.height), interpolation=cv2.INTER_AREA)

    def depth(self, index):
        # the measurement at each output pixel's centre, not an average across edges (no invented depths)
        return self._nearest(self.base.depth(index))

    def label(self, index):
        return self._nearest(self.base.label(index))

    def instance(self, index):
        return self._nearest(self.base.instance(index))


class Resized(_View):
    """Frames resampled to ``width`` x ``height``: colour by area averaging, depth, labels and instances by the
    source pixel at each output pixel's centre; K scaled to match."""

    def __init__(self, base: Dataset, width: int, height: int):
        super().__init__(base)
        if width <= 0 or height <= 0:
            raise ValueError(f"size must be positive, got {width}x{height}")
        self.width, self.height = int(width), int(height)
        self.K = scaled_intrinsics(base.K, width / base.width, height / base.height)
        self.rows, self.cols = _centre_indices(self.height, base.height), _centre_indices(self.width, base.width)

    def scene(self, name: str) -> Scene:
        return _ResizedScene(self.base.scene(name), self)
