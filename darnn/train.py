"""Training FCNs and DA-RNNs on a scenegen dataset (SGD with momentum, the paper's step schedule).

FCN and FCN-8s: one frame per iteration. DA-RNN and GRU-RNN: a clip of 3 consecutive frames of one
video per iteration, states carried by data association with the dataset's poses, the loss averaged
over the clip and back-propagated through the recurrence. Checkpoints are written atomically every
``checkpoint_every`` iterations; ``resume`` continues from the last one; a non-finite loss stops the
run and keeps the last good checkpoint.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from scenegen.dataset import Dataset
from scenegen.errors import UserError

from .allocator import retain_freed_memory
from .association import associate, carry, relative_pose
from .data import TrainSampler
from .device import pick_device
from .inputs import MODALITIES, streams
from .models import FCN, FCN8s, RecurrentFCN, load_backbone_weights

MODELS = ("fcn", "fcn8s", "darnn", "gru")
RECURRENT = ("darnn", "gru")
CHECKPOINT = "checkpoint.pt"


@dataclass
class TrainConfig:
    """Defaults are the paper's (PROTOCOL.md "Network"); CPU presets shrink width and iterations."""

    model: str = "darnn"  # fcn | fcn8s | darnn | gru
    input: str = "rgb"  # rgb | depth | normal | rgbd
    width: float = 1.0  # VGG channel multiplier (1.0 = VGG16)
    dim: int = 64  # embedding and recurrent state size
    iterations: int = 40000
    lr: float = 1e-4
    lr_step: int = 30000  # lr x lr_gamma every lr_step iterations
    lr_gamma: float = 0.1
    momentum: float = 0.9
    weight_decay: float = 5e-4
    clip_length: int = 3  # frames per iteration for the recurrent models
    jitter: bool = True
    seed: int = 0
    checkpoint_every: int = 1000
    device: str = "auto"
    backbone_weights: str | None = None  # torchvision-style VGG16 state dict, loaded into every stream

    def validate(self) -> None:
        if self.model not in MODELS:
            raise UserError(f"unknown model {self.model!r}; expected one of {', '.join(MODELS)}")
        if self.input not in MODALITIES:
            raise UserError(f"unknown input {self.input!r}; expected one of {', '.join(MODALITIES)}")
        if self.model == "fcn8s" and streams(self.input) != 1:
            raise UserError("fcn8s is single-stream; use rgb, depth or normal")
        for name in ("iterations", "lr_step", "checkpoint_every", "clip_length", "dim"):
            if getattr(self, name) <= 0:
                raise UserError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.width > 0 or not self.lr > 0:
            raise UserError("width and lr must be positive")


def build_model(cfg: TrainConfig, num_classes: int) -> torch.nn.Module:
    s = streams(cfg.input)
    if cfg.model == "fcn":
        model = FCN(num_classes, s, cfg.width, cfg.dim)
    elif cfg.model == "fcn8s":
        model = FCN8s(num_classes, cfg.width)
    else:
        model = RecurrentFCN(num_classes, s, cfg.width, cfg.dim, cell="daru" if cfg.model == "darnn" else "gru")
    if cfg.backbone_weights:
        stacks = [model.features] if cfg.model == "fcn8s" else list(
            (model.fcn if cfg.model in RECURRENT else model).encoder.streams)
        for stack in stacks:
            load_backbone_weights(stack, cfg.backbone_weights)
    return model


def pad_to_grid(model, image: torch.Tensor) -> torch.Tensor:
    """(H, W) -> (1, H', W'): zero-padded at the bottom and right to the recurrent states' grid."""
    ph, pw = model.pad_shape(*image.shape[-2:])
    return F.pad(image, (0, pw - image.shape[-1], 0, ph - image.shape[-2]))[None]


def carry_states(model, sample, prev, h, w, K: torch.Tensor, device: torch.device):
    """Associate ``sample`` with the previous frame (depth padded to the model's grid) and move the
    states onto it; the first frame (prev None) has nothing to carry. Returns (h, w, association)."""
    if prev is None:
        return None, None, None
    a = associate(pad_to_grid(model, sample.depth).to(device), pad_to_grid(model, prev.depth).to(device),
                  K.to(device), relative_pose(prev.pose, sample.pose).to(device))
    h, w = carry(a, h, w)
    return h, w, a


def recurrent_step(model, sample, prev, h, w, K: torch.Tensor, device: torch.device):
    """One frame of a recurrent model: carry the states from the previous frame, step.
    Returns (logits, h, w, association or None)."""
    h, w, a = carry_states(model, sample, prev, h, w, K, device)
    logits, h, w = model.step(sample.x[None].to(device), h, w)
    return logits, h, w, a


def clip_loss(model, clip, K: torch.Tensor, device: torch.device, recurrent: bool) -> torch.Tensor:
    """Mean cross-entropy over a clip; recurrent models carry their states along it. (Frame by frame:
    running the clip's VGG part as one batch was slower on the CPU, forward and backward.)"""
    if not recurrent:
        s = clip[0]
        return F.cross_entropy(model(s.x[None].to(device)), s.label[None].to(device))
    h = w = prev = None
    total = 0.0
    for s in clip:
        logits, h, w, _ = recurrent_step(model, s, prev, h, w, K, device)
        total = total + F.cross_entropy(logits, s.label[None].to(device))
        prev = s
    return total / len(clip)


def _save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(cfg: TrainConfig, data: Path | str, out: Path | str, resume: bool = False, progress: bool = True,
          stop_at: int | None = None) -> dict:
    """Train, checkpointing into ``out``; returns {"checkpoint", "losses", "seconds", "frames_per_second"}.

    ``stop_at``: end this call after that iteration (checkpointed), to continue later with ``resume``.
    """
    cfg.validate()
    out = Path(out)
    ds = Dataset(data)
    device = pick_device(cfg.device)
    if device.type == "cpu":
        retain_freed_memory()  # each step's activations would otherwise page-fault anew (darnn.allocator)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    model = build_model(cfg, len(ds.classes)).to(device)
    opt = torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, cfg.lr_step, cfg.lr_gamma)
    recurrent = cfg.model in RECURRENT
    sampler = TrainSampler(ds, cfg.input, cfg.clip_length if recurrent else 1, cfg.seed, cfg.jitter)
    losses: list[float] = []
    start = 0
    ckpt_path = out / CHECKPOINT
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        if ck["config"] != asdict(cfg):
            raise UserError(f"{ckpt_path} was trained with other settings; use another --out or the same settings")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        sampler.rng.bit_generator.state = ck["sampler_rng"]
        torch.set_rng_state(ck["torch_rng"])
        losses, start = ck["losses"], ck["iteration"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=1) + "\n")
    K = torch.as_tensor(ds.K, dtype=torch.float32)

    def checkpoint(iteration: int) -> None:
        _save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                      "iteration": iteration, "losses": losses, "config": asdict(cfg),
                      "sampler_rng": sampler.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                      "num_classes": len(ds.classes)}, ckpt_path)

    model.train()
    t0, frames = time.perf_counter(), 0
    end = cfg.iterations if stop_at is None else min(stop_at, cfg.iterations)
    bar = tqdm(range(start, end), desc=f"train {cfg.model}-{cfg.input}", disable=not progress,
               initial=start, total=cfg.iterations)
    for it in bar:
        clip = sampler.clip()
        loss = clip_loss(model, clip, K, device, recurrent)
        if not torch.isfinite(loss):
            kept = f"the last good checkpoint is {ckpt_path}" if ckpt_path.exists() else "no checkpoint was written"
            raise UserError(f"non-finite loss ({loss.item()}) at iteration {it + 1}; stopped, {kept}")
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
        frames += len(clip)
        bar.set_postfix(loss=f"{losses[-1]:.3f}")
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == end:
            checkpoint(it + 1)
    seconds = time.perf_counter() - t0
    (out / "losses.json").write_text(json.dumps(losses) + "\n")
    return {"checkpoint": str(ckpt_path), "losses": losses, "seconds": seconds,
            "frames_per_second": frames / seconds if seconds > 0 else 0.0}


def load_checkpoint(path: Path | str, device: str = "auto"):
    """(model in eval mode, TrainConfig) from a checkpoint written by ``train``."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"no checkpoint at {path}")
    dev = pick_device(device)
    ck = torch.load(path, map_location=dev, weights_only=False)
    cfg = TrainConfig(**{**ck["config"], "backbone_weights": None})
    model = build_model(cfg, ck["num_classes"]).to(dev)
    model.load_state_dict(ck["model"])
    model.eval()
    return model, cfg
