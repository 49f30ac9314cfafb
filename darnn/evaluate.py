"""Evaluating a trained network on the test split: each video frame by frame, recurrent states carried
along the whole video, one confusion matrix per video (their sum is the split's; the paired bootstrap
of ``darnn.metrics`` resamples them). Several variants of one recurrent network (states carried or
not, other poses) share one pass over the videos."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from scenegen import format as fmt
from scenegen.errors import UserError
from scenegen.layouts import open_dataset

from .association import association_quality
from .device import cached_casts, inference_precision
from .inference import Variant, label_videos_variants, pad_to_grid
from .metrics import ConfusionMatrix
from .train import RECURRENT, check_classes, load_checkpoint


def evaluate(checkpoint: Path | str, data, out: Path | str | None = None, split: str = "test",
             save_predictions: bool = False, device: str = "auto", progress: bool = True,
             carry_states: bool = True, poses: dict | None = None, scenes: list[str] | None = None,
             prediction_dir: Path | str | None = None, precision: str | None = None) -> dict:
    """Per-class IoU and mean IoU (background included) over ``split`` of ``data`` (a folder in any layout, a
    ``scenegen.layouts.DataSpec`` or a Dataset), and each video's confusion
    matrix; with ``out``, writes metrics.json and (``save_predictions``) ``predictions/<scene>/<frame>.png``
    (or under ``prediction_dir``) as uint8 class ids.

    Ablations of recurrent models: ``carry_states=False`` starts every frame from zero states (no data
    association); ``poses`` {scene: (N, 4, 4)} replaces the dataset's poses in the association (e.g.
    KinectFusion's). ``scenes`` limits the split to those scenes. ``precision``: None runs at the one
    the network was trained at (or fp32 where this device has no native bf16)."""
    pred_root = Path(prediction_dir) if prediction_dir is not None else (
        Path(out) / "predictions" if out is not None else None)
    result = evaluate_variants(checkpoint, data, {"eval": Variant(carry_states, poses)}, split, device, progress,
                               scenes, {"eval": pred_root} if save_predictions and pred_root is not None else None,
                               precision)["eval"]
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        fmt.write_json_atomic(Path(out) / "metrics.json", result)
    return result


def evaluate_variants(checkpoint: Path | str, data, variants: dict[str, Variant], split: str = "test",
                      device: str = "auto", progress: bool = True, scenes: list[str] | None = None,
                      prediction_dirs: dict[str, Path | str] | None = None, precision: str | None = None) -> dict:
    """``evaluate``'s result for each of several variants of one network {name: Variant} (with states
    carried, without, with other poses), in one pass over the videos: every frame goes through the
    FCN half once (``darnn.inference.label_videos_variants``), so three variants cost little more
    than one, with the same figures as separate runs. ``prediction_dirs`` {name: folder} saves that
    variant's predicted labels. Each variant's frames_per_second is what it would run at alone: the
    shared work (loading, FCN half, scoring) plus its own association and recurrence."""
    model, cfg = load_checkpoint(checkpoint, device)
    dev = next(model.parameters()).device
    prec = inference_precision(precision, cfg.precision, dev)
    ds = open_dataset(data)
    if not ds.has_labels:
        raise UserError(f"{ds.root} ({ds.layout}) has no labels to score against")
    check_classes(model, ds.classes, str(ds.root))
    recurrent = cfg.model in RECURRENT
    try:
        scenes = scenes if scenes is not None else ds.scene_names(split)
    except KeyError:
        raise UserError(f"{ds.root} has no split {split!r} (it has {', '.join(ds.splits)})") from None
    if not scenes:
        raise UserError(f"{ds.root}: the {split} split has no scenes")
    instances = "instance" in ds.passes  # association quality needs them
    names = list(variants)
    pred_roots = {k: Path(v) for k, v in (prediction_dirs or {}).items()}
    per_scene = {k: {name: ConfusionMatrix(len(ds.classes)) for name in scenes} for k in names}
    quality = {k: [] for k in names}
    own = dict.fromkeys(names, 0.0)  # seconds each variant spent alone (association, recurrence)
    frames, t0 = 0, time.perf_counter()
    bar = tqdm(total=sum(len(ds.scene(n)) for n in scenes), desc=f"evaluate {cfg.model}-{cfg.input}",
               disable=not progress)
    with cached_casts():  # the weights' bf16 copies made once for the whole evaluation
        for row in label_videos_variants(model, recurrent, cfg.input, ds, scenes, dev, prec,
                                         [variants[k] for k in names]):
            for k, f in zip(names, row):
                own[k] += f.seconds
                if f.association is not None and instances:
                    quality[k].append(association_quality(f.association, *(pad_to_grid(model, t).to(dev) for t in
                                                                           (f.sample.depth, f.sample.instance,
                                                                            f.prev.instance))))
                pred = f.logits.argmax(1)[0].cpu().numpy().astype(np.uint8)
                per_scene[k][f.scene].update(f.sample.label.numpy(), pred)
                if k in pred_roots:
                    (pred_roots[k] / f.scene).mkdir(parents=True, exist_ok=True)
                    fmt.write_png(pred_roots[k] / f.scene / f"{f.index:06d}.png", pred)
            frames += 1
            bar.update()
    bar.close()
    shared = time.perf_counter() - t0 - sum(own.values())
    results = {}
    for k in names:
        cm = ConfusionMatrix(len(ds.classes))
        for c in per_scene[k].values():
            cm.matrix += c.matrix
        iou = cm.iou()
        seconds = shared + own[k]
        results[k] = {
            "model": cfg.model, "input": cfg.input, "split": split, "frames": frames,
            "carry_states": variants[k].carry, "poses": "dataset" if variants[k].poses is None else "given",
            "precision": prec,
            "per_class_iou": {c["name"]: (None if np.isnan(v) else float(v)) for c, v in zip(ds.classes, iou)},
            "mean_iou": cm.mean_iou(), "pixel_accuracy": cm.pixel_accuracy(),
            "confusion_matrix": cm.matrix.tolist(),
            "scene_confusion_matrices": {name: c.matrix.tolist() for name, c in per_scene[k].items()},
            "frames_per_second": frames / seconds if seconds > 0 else 0.0,
        }
        if quality[k]:
            results[k]["association"] = {m: float(np.mean([q[m] for q in quality[k]])) for m in quality[k][0]}
    return results


def iou_from_predictions(pred_root: Path | str, data, split: str = "test") -> dict[str, float | None]:
    """Recompute per-class IoU from saved prediction PNGs (what anyone can do with a results folder)."""
    ds = open_dataset(data)
    cm = ConfusionMatrix(len(ds.classes))
    for name in ds.scene_names(split):
        scene = ds.scene(name)
        for i in range(len(scene)):
            cm.update(scene.label(i), fmt.read_png(Path(pred_root) / name / f"{i:06d}.png"))
    return {c["name"]: (None if np.isnan(v) else float(v)) for c, v in zip(ds.classes, cm.iou())}
