"""Evaluating a trained network on the test split: each video frame by frame, recurrent states carried
along the whole video, one confusion matrix over all test frames."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from scenegen import format as fmt
from scenegen.dataset import Dataset

from .association import association_quality
from .data import load_sample
from .metrics import ConfusionMatrix
from .train import RECURRENT, load_checkpoint, pad_to_grid, recurrent_step


@torch.no_grad()
def evaluate(checkpoint: Path | str, data: Path | str, out: Path | str | None = None, split: str = "test",
             save_predictions: bool = False, device: str = "auto", progress: bool = True,
             carry_states: bool = True, poses: dict | None = None, scenes: list[str] | None = None,
             prediction_dir: Path | str | None = None) -> dict:
    """Per-class IoU and mean IoU (background included) over ``split``; with ``out``, writes
    metrics.json and (``save_predictions``) ``predictions/<scene>/<frame>.png`` (or under
    ``prediction_dir``) as uint8 class ids.

    Ablations of recurrent models: ``carry_states=False`` starts every frame from zero states (no data
    association); ``poses`` {scene: (N, 4, 4)} replaces the dataset's poses in the association (e.g.
    KinectFusion's). ``scenes`` limits the split to those scenes."""
    model, cfg = load_checkpoint(checkpoint, device)
    dev = next(model.parameters()).device
    ds = Dataset(data)
    cm = ConfusionMatrix(len(ds.classes))
    K = torch.as_tensor(ds.K, dtype=torch.float32, device=dev)
    recurrent = cfg.model in RECURRENT
    quality = []
    frames, t0 = 0, time.perf_counter()
    scenes = scenes if scenes is not None else ds.scene_names(split)
    pred_root = Path(prediction_dir) if prediction_dir is not None else (Path(out) / "predictions" if out is not None else None)
    for name in tqdm(scenes, desc=f"evaluate {cfg.model}-{cfg.input}", disable=not progress):
        scene = ds.scene(name)
        h = w = prev = None
        pred_dir = pred_root / name if (pred_root is not None and save_predictions) else None
        if pred_dir is not None:
            pred_dir.mkdir(parents=True, exist_ok=True)
        for i in range(len(scene)):
            s = load_sample(ds, scene, i, cfg.input)
            if poses is not None:
                s.pose = torch.as_tensor(poses[name][i], dtype=torch.float64)
            if recurrent and not carry_states:
                logits = model.step(s.x[None].to(dev))[0]
            elif recurrent:
                logits, h, w, a = recurrent_step(model, s, prev, h, w, K, dev)
                if a is not None:
                    quality.append(association_quality(a, *(pad_to_grid(model, t).to(dev)
                                                             for t in (s.depth, s.instance, prev.instance))))
                prev = s
            else:
                logits = model(s.x[None].to(dev))
            pred = logits.argmax(1)[0].cpu().numpy().astype(np.uint8)
            cm.update(s.label.numpy(), pred)
            frames += 1
            if pred_dir is not None:
                fmt.write_png(pred_dir / f"{i:06d}.png", pred)
    seconds = time.perf_counter() - t0
    iou = cm.iou()
    result = {
        "model": cfg.model, "input": cfg.input, "split": split, "frames": frames, "carry_states": carry_states,
        "poses": "dataset" if poses is None else "given",
        "per_class_iou": {c["name"]: (None if np.isnan(v) else float(v)) for c, v in zip(ds.classes, iou)},
        "mean_iou": cm.mean_iou(), "pixel_accuracy": cm.pixel_accuracy(),
        "confusion_matrix": cm.matrix.tolist(), "frames_per_second": frames / seconds if seconds else 0.0,
    }
    if quality:
        result["association"] = {k: float(np.mean([q[k] for q in quality])) for k in quality[0]}
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        fmt.write_json_atomic(Path(out) / "metrics.json", result)
    return result


def iou_from_predictions(pred_root: Path | str, data: Path | str, split: str = "test") -> dict[str, float | None]:
    """Recompute per-class IoU from saved prediction PNGs (what anyone can do with a results folder)."""
    ds = Dataset(data)
    cm = ConfusionMatrix(len(ds.classes))
    for name in ds.scene_names(split):
        scene = ds.scene(name)
        for i in range(len(scene)):
            cm.update(scene.frame(i).label, fmt.read_png(Path(pred_root) / name / f"{i:06d}.png"))
    return {c["name"]: (None if np.isnan(v) else float(v)) for c, v in zip(ds.classes, cm.iou())}
