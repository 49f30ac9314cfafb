"""Training and evaluation samples from a dataset in any layout (``scenegen.dataset``'s interface is the only reader)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from PIL import Image

from scenegen.dataset import IGNORE, Dataset, Scene

from .inputs import make_input


@dataclass
class Sample:
    x: torch.Tensor  # (C, H, W) network input
    label: torch.Tensor  # (H, W) long class ids, IGNORE (255) where a pixel has no label (or the dataset has none)
    depth: torch.Tensor  # (H, W) float32 metres
    instance: torch.Tensor  # (H, W) long (zeros where the dataset has no instances)
    pose: torch.Tensor  # (4, 4) float64 camera to world


def color_jitter(color: np.ndarray, rng: np.random.Generator, hue_deg: float = 9.0, sat: float = 12.8,
                 light: float = 12.8) -> np.ndarray:
    """The protocol's jitter (hue +-9 deg, saturation and lightness +-12.8 of 255), done in PIL's HSV
    space with V standing in for lightness. (H, W, 3) uint8 -> (H, W, 3) uint8."""
    hsv = np.asarray(Image.fromarray(color).convert("HSV")).astype(np.int16)
    hsv[..., 0] = (hsv[..., 0] + int(round(rng.uniform(-hue_deg, hue_deg) * 255 / 360))) % 256
    hsv[..., 1] = np.clip(hsv[..., 1] + int(round(rng.uniform(-sat, sat))), 0, 255)
    hsv[..., 2] = np.clip(hsv[..., 2] + int(round(rng.uniform(-light, light))), 0, 255)
    return np.asarray(Image.fromarray(hsv.astype(np.uint8), "HSV").convert("RGB"))


def load_sample(ds: Dataset, scene: Scene, index: int, modality: str,
                rng: np.random.Generator | None = None) -> Sample:
    f = scene.frame(index)
    color = color_jitter(f.color, rng) if rng is not None else f.color
    label = f.label if f.label is not None else np.full(f.depth.shape, IGNORE, np.uint8)
    instance = f.instance if f.instance is not None else np.zeros(f.depth.shape, np.uint8)
    return Sample(make_input(modality, color, f.depth, ds.K), torch.from_numpy(label.astype(np.int64)),
                  torch.from_numpy(f.depth), torch.from_numpy(instance.astype(np.int64)),
                  torch.from_numpy(np.ascontiguousarray(f.pose)))


class TrainSampler:
    """Random clips of ``length`` consecutive frames of one train video (length 1: single frames).

    One random stream per slot of the global batch (``slots``: this rank's, ``rank * batch + b``): slot 0
    is seeded by ``seed`` (a single-process, batch-1 run is what it always was), slot j by (seed, j). Two
    ranks of batch 1 therefore draw exactly the clips one process of batch 2 draws.
    """

    def __init__(self, ds: Dataset, modality: str, length: int, seed: int, jitter: bool = True,
                 slots: list[int] | None = None):
        self.ds, self.modality, self.length, self.jitter = ds, modality, length, jitter
        self.scenes = [ds.scene(n) for n in ds.scene_names("train")]
        if not self.scenes:
            raise ValueError("the dataset has no train scenes")
        if min(len(s) for s in self.scenes) < length:
            raise ValueError(f"train videos are shorter than a clip of {length} frames")
        self.slots = list(slots) if slots is not None else [0]
        self.rngs = {j: np.random.default_rng(seed if j == 0 else [seed, j]) for j in self.slots}

    def state(self) -> dict:
        """{slot: bit-generator state}, for a checkpoint."""
        return {j: rng.bit_generator.state for j, rng in self.rngs.items()}

    def set_state(self, state: dict) -> None:
        for j, rng in self.rngs.items():
            rng.bit_generator.state = state[j]

    def batch(self) -> list[list[Sample]]:
        """One clip per slot."""
        return [self._clip(self.rngs[j]) for j in self.slots]

    def _clip(self, rng: np.random.Generator) -> list[Sample]:
        scene = self.scenes[int(rng.integers(len(self.scenes)))]
        start = int(rng.integers(len(scene) - self.length + 1))
        jitter_rng = np.random.default_rng(rng.integers(2**63)) if self.jitter else None
        # one jitter draw per clip: consecutive frames of a video share their lighting
        state = None if jitter_rng is None else jitter_rng.bit_generator.state
        out = []
        for i in range(start, start + self.length):
            if state is not None:
                jitter_rng.bit_generator.state = state
            out.append(load_sample(self.ds, scene, i, self.modality, jitter_rng))
        return out


def stack_samples(samples: list[Sample]) -> Sample:
    """Samples of one time step of several clips as one batched Sample: every field gains a leading B."""
    return Sample(*(torch.stack([getattr(s, f) for s in samples]) for f in ("x", "label", "depth", "instance",
                                                                              "pose")))


def class_weights(ds: Dataset, power: float, split: str = "train") -> list[float]:
    """Per-class loss weights (median frequency / frequency) ** power over ``split``'s label passes, where a
    class's frequency is its pixels over the pixels of the frames it appears in (Eigen & Fergus 2015's
    median-frequency balancing at power 1; power 0: all ones). A class absent from the split gets 1.
    Unlabelled pixels (IGNORE) count for no class and in no frame's size."""
    n = len(ds.classes)
    if power == 0:
        return [1.0] * n
    pixels, seen = np.zeros(n), np.zeros(n)
    for name in ds.scene_names(split):
        scene = ds.scene(name)
        for i in range(len(scene)):
            label = scene.label(i)
            c = np.bincount(label.ravel(), minlength=n)[:n]
            pixels += c
            seen += (c > 0) * c.sum()
    present = pixels > 0
    freq = np.where(present, pixels / np.maximum(seen, 1), 0.0)
    w = np.ones(n)
    w[present] = (np.median(freq[present]) / freq[present]) ** power
    return [float(x) for x in w]
