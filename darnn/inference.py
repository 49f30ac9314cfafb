"""Running a network over frames and videos: one place for the padding to the state grid, the data
association between frames, the precision the network runs at, and the frame loop that training's
validation curve and ``evaluate`` share.

Precision: under bf16 only the network (VGG streams, embedding, classifier) runs in bf16 autocast; the
association, the carried states, the DA-RU update (``RecurrentFCN.step`` leaves autocast for it),
losses and metrics stay in fp32.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Iterator

import torch
import torch.nn.functional as F

from scenegen.dataset import Dataset

from .association import Association, associate, carry, relative_pose
from .data import Sample, load_sample
from .device import autocast


def batched(t: torch.Tensor, ndim: int) -> torch.Tensor:
    """``t`` with a leading batch axis: as is when it has ``ndim`` axes, else unsqueezed (one frame)."""
    return t if t.ndim == ndim else t[None]


def pad_to_grid(model, image: torch.Tensor) -> torch.Tensor:
    """(H, W) or (B, H, W) -> (1 or B, H', W'): zero-padded at the bottom and right to the recurrent states' grid."""
    ph, pw = model.pad_shape(*image.shape[-2:])
    return F.pad(batched(image, 3), (0, pw - image.shape[-1], 0, ph - image.shape[-2]))


def carry_states(model, sample: Sample, prev: Sample | None, h, w, K: torch.Tensor, device: torch.device):
    """Associate ``sample`` with the previous frame (depth padded to the model's grid) and move the
    states onto it; the first frame (prev None) has nothing to carry. Returns (h, w, association).
    A batched sample (``darnn.data.stack_samples``) associates each batch item with its own poses."""
    if prev is None:
        return None, None, None
    a = associate(pad_to_grid(model, sample.depth).to(device), pad_to_grid(model, prev.depth).to(device),
                  K.to(device), relative_pose(prev.pose, sample.pose).to(device))
    h, w = carry(a, h, w)
    return h, w, a


def frame_logits(model, sample: Sample, device: torch.device, precision: str = "fp32") -> torch.Tensor:
    """A single-frame network (or a recurrent one from zero states): (1, n, H, W) float32 logits."""
    with autocast(device, precision):
        out = model(sample.x[None].to(device)) if not hasattr(model, "step") else model.step(sample.x[None].to(device))[0]
    return out.float()


def recurrent_step(model, sample: Sample, prev: Sample | None, h, w, K: torch.Tensor, device: torch.device,
                   precision: str = "fp32"):
    """One frame (or a batched time step) of a recurrent model: carry the states from the previous frame
    (fp32), step. Returns (float32 logits (B, n, H, W), h, w, association or None)."""
    h, w, a = carry_states(model, sample, prev, h, w, K, device)
    with autocast(device, precision):
        logits, h, w = model.step(batched(sample.x, 4).to(device), h, w)
    return logits.float(), h, w, a


@dataclass
class LabelledFrame:
    scene: str
    index: int
    sample: Sample
    prev: Sample | None  # the frame the states were carried from (recurrent models), else None
    logits: torch.Tensor  # (1, n, H, W) float32
    association: Association | None
    seconds: float = 0.0  # spent on this variant alone (``label_videos_variants``): association and recurrence


@dataclass(eq=False)
class Variant:
    """One way to run a recurrent network along a video: states carried by data association with the
    dataset's poses or with ``poses`` {scene: (N, 4, 4)} (e.g. KinectFusion's), or (``carry=False``)
    every frame from zero states, the no-association ablation. Single-frame networks ignore it."""

    carry: bool = True
    poses: dict | None = None


@torch.no_grad()
def label_videos(model, recurrent: bool, modality: str, ds: Dataset, scenes: list[str], device: torch.device,
                 precision: str = "fp32", carry: bool = True, poses: dict | None = None) -> Iterator[LabelledFrame]:
    """Each video frame by frame, recurrent states carried along the whole video (one ``Variant``)."""
    for frames in label_videos_variants(model, recurrent, modality, ds, scenes, device, precision,
                                        [Variant(carry, poses)]):
        yield frames[0]


@torch.no_grad()
def label_videos_variants(model, recurrent: bool, modality: str, ds: Dataset, scenes: list[str],
                          device: torch.device, precision: str,
                          variants: list[Variant]) -> Iterator[list[LabelledFrame]]:
    """Each video frame by frame under several variants at once: one LabelledFrame per variant and frame.
    A frame is loaded and sent through the network's FCN half once, then through the recurrence once
    per variant, each with its own states; the logits equal those of separate runs, bit for bit, at
    about the cost of one run (the FCN half is nearly all of it)."""
    K = torch.as_tensor(ds.K, dtype=torch.float32, device=device)
    for name in scenes:
        scene = ds.scene(name)
        states = [(None, None, None)] * len(variants)  # (h, w, previous sample) per variant
        for i in range(len(scene)):
            s = load_sample(ds, scene, i, modality)
            if not recurrent:
                f = LabelledFrame(name, i, s, None, frame_logits(model, s, device, precision), None)
                yield [f] * len(variants)
                continue
            with autocast(device, precision):
                e, size = model.embed(batched(s.x, 4).to(device))
            out = []
            for j, v in enumerate(variants):
                t0 = time.perf_counter()
                sv = s if v.poses is None else replace(s, pose=torch.as_tensor(v.poses[name][i], dtype=torch.float64))
                h, w, prev = states[j]
                h, w, a = carry_states(model, sv, prev, h, w, K, device) if v.carry else (None, None, None)
                logits, h, w = model.recur(e, h, w, size)
                states[j] = (h, w, sv)
                out.append(LabelledFrame(name, i, sv, prev if v.carry else None, logits.float(), a,
                                         time.perf_counter() - t0))
            yield out
