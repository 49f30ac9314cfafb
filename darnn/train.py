"""Training FCNs and DA-RNNs on a dataset in any layout (SGD with momentum, the paper's step schedule).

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
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from scenegen.allocator import retain_freed_memory
from scenegen.dataset import IGNORE
from scenegen.errors import UserError
from scenegen.layouts import open_dataset

from . import distributed
from .data import TrainSampler, class_weights, stack_samples
from .device import autocast, cached_casts, pick_device, pick_precision
from .inference import batched, label_videos, recurrent_step
from .inputs import MODALITIES, streams
from .metrics import ConfusionMatrix
from .tblog import TrainLog
from .models import FCN, FCN8s, RecurrentFCN
from .models import backbone as backbone_lib

MODELS = ("fcn", "fcn8s", "darnn", "gru")
RECURRENT = ("darnn", "gru")
GRU_STARTS = ("default", "identity")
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
    backbone_weights: str | None = None  # "hed", a .weights.h5 or a torchvision .pth: every stream starts from it
    backbone_sha256: str | None = None  # of that file, filled in by train()
    precision: str = "auto"  # auto | fp32 | bf16 (the network's convolutions; train() records the one used)
    val_every: int = 0  # validation mean IoU every this many iterations (0: no validation curve)
    val_scenes: int = 3  # on the first this many videos of the validation split
    validation_split: str = "val"  # never the test split: choices made on the curve would be made on test
    validation_scenes: list | None = None  # the videos the curve ran on, filled in by train()
    # DA-RNN / GRU-RNN only: start the FCN part (encoder, embedding, classifier) from this trained FCN
    # checkpoint of the same input instead of the backbone alone (a variant; the paper starts from VGG16)
    init_from: str | None = None
    init_sha256: str | None = None  # of that checkpoint, filled in by train()
    # GRU-RNN only: the ConvGRU's input scale s and its start, "default" (PyTorch's init) or "identity"
    # (ConvGRU.start_as_identity: candidate = x, update gate sigmoid(gru_update_bias)); darnn.models.recurrent
    gru_scale: float = 1.0
    gru_start: str = "default"
    gru_update_bias: float = 0.0
    # A class-balanced loss (a variant; the paper's is plain cross-entropy): pixels of class c weighted by
    # (median frequency / frequency of c) ** class_weight_power over the train split (darnn.data.class_weights)
    class_weight_power: float = 0.0
    class_weights: list | None = None  # the weights that gives, filled in by train()
    batch: int = 1  # clips (recurrent) or frames per rank per iteration, the loss averaged over them
    ranks: int = 1  # data-parallel processes (torchrun), filled in by train()
    effective_batch: int = 1  # ranks x batch, filled in by train(); iterations and lr_step count global steps

    def validate(self) -> None:
        if self.model not in MODELS:
            raise UserError(f"unknown model {self.model!r}; expected one of {', '.join(MODELS)}")
        if self.input not in MODALITIES:
            raise UserError(f"unknown input {self.input!r}; expected one of {', '.join(MODALITIES)}")
        if self.model == "fcn8s" and streams(self.input) != 1:
            raise UserError("fcn8s is single-stream; use rgb, depth or normal")
        for name in ("iterations", "lr_step", "checkpoint_every", "clip_length", "dim", "val_scenes", "batch"):
            if getattr(self, name) <= 0:
                raise UserError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.class_weight_power >= 0:
            raise UserError(f"class_weight_power must be >= 0, got {self.class_weight_power}")
        if self.val_every < 0:
            raise UserError(f"val_every must be >= 0, got {self.val_every}")
        if self.validation_split == "test":
            raise UserError("the validation curve runs on a split of its own, never on test")
        if not self.width > 0 or not self.lr > 0:
            raise UserError("width and lr must be positive")
        if self.gru_start not in GRU_STARTS:
            raise UserError(f"unknown gru_start {self.gru_start!r}; expected one of {', '.join(GRU_STARTS)}")
        if not self.gru_scale > 0:
            raise UserError(f"gru_scale must be positive, got {self.gru_scale}")
        if self.model != "gru" and (self.gru_start != "default" or self.gru_scale != 1.0 or self.gru_update_bias):
            raise UserError(f"gru_scale, gru_start and gru_update_bias configure GRU-RNN; {self.model} has no GRU")
        if self.init_from and self.model not in RECURRENT:
            raise UserError(f"--init-from starts a recurrent model from a trained FCN; {self.model} is not one")


def build_model(cfg: TrainConfig, num_classes: int) -> torch.nn.Module:
    s = streams(cfg.input)
    if cfg.model == "fcn":
        model = FCN(num_classes, s, cfg.width, cfg.dim)
    elif cfg.model == "fcn8s":
        model = FCN8s(num_classes, cfg.width)
    else:
        model = RecurrentFCN(num_classes, s, cfg.width, cfg.dim, cell="daru" if cfg.model == "darnn" else "gru",
                             gru_scale=cfg.gru_scale)
        if cfg.model == "gru" and cfg.gru_start == "identity":
            model.cell.start_as_identity(cfg.gru_update_bias)
    if cfg.backbone_weights:
        layers = backbone_lib.read_vgg16(backbone_lib.resolve(cfg.backbone_weights).path)
        stacks = [model.features] if cfg.model == "fcn8s" else list(
            (model.fcn if cfg.model in RECURRENT else model).encoder.streams)
        for stack in stacks:
            backbone_lib.load_backbone(stack, layers, cfg.backbone_weights)
    # channels-last convolution weights (so every convolution's output is, whatever its input): oneDNN's
    # convolutions and the max pools run faster on NHWC than on NCHW on the CPU (bf16 max pooling 20x, a
    # DA-RNN RGB-D bf16 training step 680 -> 540 ms, its inference step 84 -> 69 ms at 160x120).
    # FCN-8s stays as it was: its training step ran 6-10% slower channels-last (fc6, a MatmulConv2d that
    # reads its weight as a matrix, unfolds pool5). The recurrent cell's 1x1 gate too: its gradient comes
    # back NCHW, and a weight whose strides differ from its gradient's makes DDP's buckets copy (and warn).
    if cfg.model != "fcn8s":
        (model.fcn if cfg.model in RECURRENT else model).to(memory_format=torch.channels_last)
    return model


def init_from_fcn(model: RecurrentFCN, cfg: TrainConfig, num_classes: int, device: torch.device) -> None:
    """Load the FCN checkpoint ``cfg.init_from`` into ``model.fcn``; it must be an FCN of the same input and size."""
    path = Path(cfg.init_from)
    try:
        ck = torch.load(path, map_location=device, weights_only=False)
        made = ck["config"]
    except Exception as e:  # a corrupt or foreign file: torch raises many kinds
        raise UserError(f"--init-from {path} is not a checkpoint written by darnn-bench train: {e}") from None
    want = {"model": "fcn", "input": cfg.input, "width": cfg.width, "dim": cfg.dim}
    got = {k: made.get(k) for k in want}
    if got != want or ck.get("num_classes") != num_classes:
        raise UserError(f"--init-from {path} is a {got['model']} on {got['input']} (width {got['width']}, dim "
                        f"{got['dim']}, {ck.get('num_classes')} classes); this run needs an fcn on {cfg.input} "
                        f"(width {cfg.width}, dim {cfg.dim}, {num_classes} classes)")
    model.fcn.load_state_dict(ck["model"])


def sgd(params, lr: float, momentum: float, weight_decay: float) -> torch.optim.SGD:
    """SGD with momentum, with torch's fused kernel where it has one for the device: one pass over each
    tensor instead of several (FCN-8s's 134M parameters: a step of 0.07 s against 0.46 s on 2 CPU cores)."""
    params = list(params)
    try:
        return torch.optim.SGD(params, lr=lr, momentum=momentum, weight_decay=weight_decay, fused=True)
    except (RuntimeError, ValueError):  # no fused kernel for this device or dtype
        return torch.optim.SGD(params, lr=lr, momentum=momentum, weight_decay=weight_decay)


def clip_loss(model, clip, K: torch.Tensor, device: torch.device, recurrent: bool,
              precision: str = "fp32", weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean cross-entropy (fp32) over a clip, a list of one Sample per time step, each a single frame or a
    batch of B clips' frames (``darnn.data.stack_samples``): the mean is then over the batch too.
    Recurrent models carry their states along it. ``weight`` (n,): per-class weights, the mean then
    weighted (``torch.nn.functional.cross_entropy``). (Frame by frame: running the clip's VGG part as
    one batch was slower on the CPU, forward and backward.)"""
    if not recurrent:
        s = clip[0]
        with autocast(device, precision):
            logits = model(batched(s.x, 4).to(device))
        return F.cross_entropy(logits.float(), batched(s.label, 3).to(device), weight=weight, ignore_index=IGNORE)
    h = w = prev = None
    total = 0.0
    for s in clip:
        logits, h, w, _ = recurrent_step(model, s, prev, h, w, K, device, precision)
        total = total + F.cross_entropy(logits, batched(s.label, 3).to(device), weight=weight, ignore_index=IGNORE)
        prev = s
    return total / len(clip)


class ClipLoss(torch.nn.Module):
    """The network and its training loss as one module, so that DistributedDataParallel sees the forward
    of every step (the recurrent models step through ``model.step``, which DDP would not see)."""

    def __init__(self, model: torch.nn.Module, K: torch.Tensor, recurrent: bool, precision: str,
                 weight: torch.Tensor | None = None):
        super().__init__()
        self.model, self.recurrent, self.precision = model, recurrent, precision
        self.register_buffer("K", K, persistent=False)
        self.register_buffer("weight", weight, persistent=False)

    def forward(self, clip) -> torch.Tensor:
        return clip_loss(self.model, clip, self.K, self.K.device, self.recurrent, self.precision, self.weight)


def _save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(cfg: TrainConfig, data, out: Path | str, resume: bool = False, progress: bool = True,
          stop_at: int | None = None) -> dict:
    """Train, checkpointing into ``out``; returns {"checkpoint", "losses", "seconds", "frames_per_second", ...}.
    ``data``: a dataset folder in any layout, a ``scenegen.layouts.DataSpec`` or an opened Dataset.

    ``stop_at``: end this call after that iteration (checkpointed), to continue later with ``resume``.
    Under torchrun every rank calls this: DistributedDataParallel averages the ranks' gradients, each rank
    draws its own clips (``TrainSampler`` slots), rank 0 alone writes files and runs the validation curve.
    """
    cfg.validate()
    out = Path(out)
    ds = open_dataset(data)
    if not ds.has_labels:
        raise UserError(f"{ds.root} ({ds.layout}) has no labels to train on")
    if cfg.val_every and cfg.validation_split not in ds.splits:
        raise UserError(f"{ds.root} has no {cfg.validation_split} split for the validation curve (it has "
                        f"{', '.join(ds.splits)}): render with --val-scenes, or hold training videos out "
                        f"(DataSpec val_from_train)")
    val_names = ds.scene_names(cfg.validation_split)[:cfg.val_scenes] if cfg.val_every else []
    device = pick_device(cfg.device)
    world = distributed.init(device)
    if cfg.init_from and not Path(cfg.init_from).is_file():
        raise UserError(f"--init-from: no checkpoint at {cfg.init_from}")
    # recorded as used: the precision "auto" picked here, the backbone's and the starting FCN's checksums, the batch
    cfg = replace(cfg, precision=pick_precision(cfg.precision, device),
                  backbone_sha256=backbone_lib.resolve(cfg.backbone_weights).sha256 if cfg.backbone_weights else None,
                  init_sha256=backbone_lib.file_sha256(Path(cfg.init_from)) if cfg.init_from else None,
                  class_weights=class_weights(ds, cfg.class_weight_power) if cfg.class_weight_power else None,
                  ranks=world.size, effective_batch=world.size * cfg.batch, validation_scenes=val_names)
    if device.type == "cpu":
        retain_freed_memory()  # each step's activations would otherwise page-fault anew (scenegen.allocator)
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank
    np.random.seed(cfg.seed)
    model = build_model(cfg, len(ds.classes)).to(device)
    opt = sgd(model.parameters(), cfg.lr, cfg.momentum, cfg.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, cfg.lr_step, cfg.lr_gamma)
    recurrent = cfg.model in RECURRENT
    slots = list(range(world.rank * cfg.batch, (world.rank + 1) * cfg.batch))
    sampler = TrainSampler(ds, cfg.input, cfg.clip_length if recurrent else 1, cfg.seed, cfg.jitter, slots)
    losses: list[float] = []
    validation: list[dict] = []  # {"iteration", "mean_iou"} on the first val_scenes validation videos
    digests: list[dict] = []  # data-parallel runs: {"iteration", "digests"} of every rank's weights
    start = 0
    ckpt_path = out / CHECKPOINT
    if resume and ckpt_path.exists():  # every rank reads the one checkpoint rank 0 wrote
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        if config_as_today(ck["config"]) != asdict(cfg):
            raise UserError(f"{ckpt_path} was trained with other settings; use another --out or the same settings")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        rng = ck["sampler_rng"]
        sampler.set_state(rng if isinstance(rng, dict) and "state" not in rng else {0: rng})  # one stream, before
        torch.set_rng_state(ck["torch_rng"])
        losses, start, validation = ck["losses"], ck["iteration"], ck.get("validation", [])
        digests = ck.get("rank_digests", [])
    elif cfg.init_from:
        init_from_fcn(model, cfg, len(ds.classes), device)
    if world.rank:
        torch.manual_seed(cfg.seed + 7919 * world.rank)  # dropout (FCN-8s): other masks on every rank
    K = torch.as_tensor(ds.K, dtype=torch.float32)
    weight = torch.tensor(cfg.class_weights, dtype=torch.float32) if cfg.class_weights else None
    net = ClipLoss(model, K, recurrent, cfg.precision, weight).to(device)
    if world.distributed:  # broadcasts rank 0's weights, then averages gradients in backward
        net = torch.nn.parallel.DistributedDataParallel(net)
    if world.main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=1) + "\n")
    log = TrainLog(out, enabled=world.main, purge_step=start + 1 if start else None)
    # the frames whose predicted labels go to TensorBoard: a validation video's, else a training video's
    picture_scene = val_names[:1] or ds.scene_names("train")[:1]

    def checkpoint(iteration: int) -> None:
        states = {j: st for part in distributed.gather_objects(sampler.state()) for j, st in part.items()}
        if world.distributed:
            ranks = distributed.gather_objects(distributed.weight_digest(model))
            digests.append({"iteration": iteration, "digests": ranks})
            if len(set(ranks)) > 1:
                raise UserError(f"the {world.size} ranks hold different weights at iteration {iteration}: the "
                                f"data-parallel run diverged (a rank saw other data or settings?)")
        if world.main:
            _save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(),
                          "scheduler": sched.state_dict(), "iteration": iteration, "losses": losses,
                          "validation": validation, "rank_digests": digests, "config": asdict(cfg),
                          "sampler_rng": states, "torch_rng": torch.get_rng_state(),
                          "num_classes": len(ds.classes), "classes": ds.classes}, ckpt_path)

    def pictures(iteration: int, frames: list | None = None) -> None:
        """Three frames of the first test video to TensorBoard (``frames``: that video, already labelled)."""
        if frames is None:
            model.eval()
            with cached_casts():  # (the weights do not change while it labels)
                frames = [(f.logits.argmax(1)[0].cpu().numpy(), f.sample.label.numpy())
                          for f in label_videos(model, recurrent, cfg.input, ds, picture_scene, device, cfg.precision)]
            model.train()
        picked = [frames[i] for i in sorted({0, len(frames) // 2, len(frames) - 1})]
        log.labels(iteration, [p for p, _ in picked], [t for _, t in picked], ds.classes)

    def validate(iteration: int) -> None:
        model.eval()
        cm = ConfusionMatrix(len(ds.classes))
        first = []  # the first validation video is the pictures' video: its labels are logged from here
        with cached_casts():  # the weights' bf16 copies made once for the validation, dropped before training goes on
            for f in label_videos(model, recurrent, cfg.input, ds, val_names, device, cfg.precision):
                pred, truth = f.logits.argmax(1)[0].cpu().numpy(), f.sample.label.numpy()
                cm.update(truth, pred)
                if [f.scene] == picture_scene:
                    first.append((pred, truth))
        validation.append({"iteration": iteration, "mean_iou": cm.mean_iou()})
        model.train()
        if log.enabled and first:
            pictures(iteration, first)

    validating = bool(world.main and val_names and cfg.val_every)
    net.train()
    t0, frames = time.perf_counter(), 0
    end = cfg.iterations if stop_at is None else min(stop_at, cfg.iterations)
    bar = tqdm(range(start, end), desc=f"train {cfg.model}-{cfg.input}", disable=not (progress and world.main),
               initial=start, total=cfg.iterations)
    for it in bar:
        clip = [stack_samples(step) for step in zip(*sampler.batch())]  # per time step, (B, ...) tensors
        loss = net(clip)
        value = distributed.mean_scalar(loss.item(), device)  # the global batch's loss, the same on every rank
        if not np.isfinite(value):
            kept = f"the last good checkpoint is {ckpt_path}" if ckpt_path.exists() else "no checkpoint was written"
            raise UserError(f"non-finite loss ({value}) at iteration {it + 1}; stopped, {kept}")
        opt.zero_grad()
        loss.backward()
        lr = opt.param_groups[0]["lr"]  # the one this step used
        opt.step()
        sched.step()
        losses.append(value)
        log.scalars(it + 1, **{"train/loss": value, "train/lr": lr})
        frames += len(clip) * cfg.effective_batch
        if validating and ((it + 1) % cfg.val_every == 0 or it + 1 == cfg.iterations):
            t_val = time.perf_counter()
            validate(it + 1)
            log.scalars(it + 1, **{"val/mean_iou": validation[-1]["mean_iou"]})
            t0 += time.perf_counter() - t_val  # training frames/s leaves validation out
            bar.set_postfix(loss=f"{losses[-1]:.3f}", val_miou=f"{validation[-1]['mean_iou']:.3f}")
        else:
            bar.set_postfix(loss=f"{losses[-1]:.3f}")
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == end:
            if log.enabled and picture_scene and not validating:  # with a validation curve: pictures there
                t_pic = time.perf_counter()
                pictures(it + 1)
                t0 += time.perf_counter() - t_pic  # like validation, not training time
            checkpoint(it + 1)
    seconds = time.perf_counter() - t0
    log.close()
    if world.main:
        record = {"loss": losses, "validation": validation}
        if world.distributed:
            record["rank_weight_digests"] = digests
        (out / "losses.json").write_text(json.dumps(record) + "\n")
    distributed.barrier()  # the other ranks return once rank 0's files are in place
    return {"checkpoint": str(ckpt_path), "losses": losses, "validation": validation, "seconds": seconds,
            "frames_per_second": frames / seconds if seconds > 0 else 0.0, "precision": cfg.precision,
            "backbone_sha256": cfg.backbone_sha256, "ranks": cfg.ranks, "batch": cfg.batch,
            "effective_batch": cfg.effective_batch}


def config_as_today(stored: dict) -> dict:
    """A stored config as today's TrainConfig dict: fields added since take their defaults."""
    try:
        return asdict(TrainConfig(**stored))
    except TypeError:
        return stored


def load_checkpoint(path: Path | str, device: str = "auto"):
    """(model in eval mode, TrainConfig) from a checkpoint written by ``train``; ``model.class_list`` is the
    classes it was trained on ([{id, name, color}]; None for checkpoints from before they were recorded)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"no checkpoint at {path}")
    dev = pick_device(device)
    ck = torch.load(path, map_location=dev, weights_only=False)
    # the state dict holds every weight: building the model needs neither the backbone nor the FCN it started from
    cfg = TrainConfig(**{**ck["config"], "backbone_weights": None, "init_from": None})
    model = build_model(cfg, ck["num_classes"]).to(dev)
    model.load_state_dict(ck["model"])
    model.eval()
    model.class_list, model.num_classes = ck.get("classes"), ck["num_classes"]
    return model, cfg


def check_classes(model, classes: list[dict], where: str) -> None:
    """A UserError when a trained network's classes are not the dataset's (by count, and by name where the
    checkpoint records them)."""
    names = [c["name"] for c in model.class_list] if model.class_list else None
    if names is not None and names != [c["name"] for c in classes]:
        raise UserError(f"the network was trained on the classes {', '.join(names)}; {where} has "
                        f"{', '.join(c['name'] for c in classes)}")
    if model.num_classes != len(classes):
        raise UserError(f"the network labels {model.num_classes} classes; {where} has {len(classes)}")
