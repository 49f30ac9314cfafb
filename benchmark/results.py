"""``results.json`` as a tidy table: ``results.csv`` (one row per figure) and ``load()`` into pandas.

Columns: run (the results folder's name), preset, seed (an integer, or "mean" for the mean over seeds,
or "all" for a comparison made over every seed), model, input, class ("mean" for the mean over
classes), metric, value, low, high (the 95% bootstrap interval where the figure is a difference or a Table 4 mean,
else empty). Metrics: ``iou`` (test IoU, a fraction), ``iou_no_association``, ``iou_icp_poses``,
``iou_paper_start``, ``iou_fcn_start`` (the ablations), ``train_fps``, ``eval_fps``, and for a comparison (model = its name,
e.g. ``darnn-vs-fcn``) ``iou_difference``; Table 4 (model darnn, input rgbd, the first seed):
``point_precision_<poses>`` and ``point_recall_<poses>`` per class pooled over the fused videos, and
their means over classes with the 95% bootstrap interval over the videos in low / high.
``results.json`` stays the record; this is derived from it.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from scenegen import format as fmt
from scenegen.errors import UserError

from darnn.metrics import ConfusionMatrix

from .points import class_precision_recall, object_classes, points_intervals

COLUMNS = ["run", "preset", "seed", "model", "input", "class", "metric", "value", "low", "high"]
CSV_FILE = "results.csv"
_VARIANTS = {"eval": "iou", "no_association": "iou_no_association", "icp_poses": "iou_icp_poses",
             "paper_start": "iou_paper_start", "fcn_start": "iou_fcn_start"}


def _per_seed_iou(part: dict, classes: list[str]) -> list[dict[str, float]]:
    """Per seed, {class: IoU, "mean": mean IoU} from the seed's per-video confusion matrices summed."""
    out = []
    for videos in part["scene_confusion_matrices"]:
        cm = ConfusionMatrix(len(classes))
        cm.matrix = np.sum([np.asarray(m, dtype=np.int64) for m in videos.values()], axis=0)
        iou = cm.iou()
        out.append({**{c: float(v) for c, v in zip(classes, iou)}, "mean": cm.mean_iou()})
    return out


def tidy(results: dict, run: str) -> pd.DataFrame:
    """Every cell's IoUs (per seed and their mean), the ablations, frames/s and the comparisons as rows."""
    rows = []
    preset, classes = results["preset"]["name"], results["classes"]

    def add(seed, model, inp, cls, metric, value, low=None, high=None):
        rows.append({"run": run, "preset": preset, "seed": seed, "model": model, "input": inp, "class": cls,
                     "metric": metric, "value": value, "low": low, "high": high})

    for cell in results["cells"].values():
        m, i = cell["model"], cell["input"]
        for part, metric in _VARIANTS.items():
            if part not in cell:
                continue
            ev = cell[part]
            for seed, per in zip(cell["seeds"], _per_seed_iou(ev, classes)):
                for cls, v in per.items():
                    add(seed, m, i, cls, metric, v)
            for cls in classes:
                add("mean", m, i, cls, metric, ev["per_class_iou"].get(cls))
            add("mean", m, i, "mean", metric, ev["mean_iou"])
        for seed, tr in zip(cell["seeds"], cell.get("train_seeds", [cell["train"]])):
            add(seed, m, i, "mean", "train_fps", tr["frames_per_second"])
        add("mean", m, i, "mean", "eval_fps", cell["eval"]["frames_per_second"])
    for name, c in results.get("comparisons", {}).items():
        model, _, inp = name.rpartition("-")
        add("all", model, inp, "mean", "iou_difference", c["difference"], c["low"], c["high"])
    objects, ci = object_classes(results), points_intervals(results)
    for poses, scenes in (results.get("mapping") or {}).items():
        for cls, (precision, recall) in class_precision_recall(scenes, objects).items():
            add(results.get("seed", 0), "darnn", "rgbd", cls, f"point_precision_{poses}", precision)
            add(results.get("seed", 0), "darnn", "rgbd", cls, f"point_recall_{poses}", recall)
        for k in ("precision", "recall"):
            m = ci[poses][k]
            add(results.get("seed", 0), "darnn", "rgbd", "mean", f"point_{k}_{poses}", m["value"], m["low"], m["high"])
    frame = pd.DataFrame(rows, columns=COLUMNS)
    return frame.astype({"value": "float64", "low": "float64", "high": "float64"})


def write_csv(results: dict, root: Path) -> Path:
    """``root/results.csv`` from ``results`` (atomically)."""
    path = Path(root) / CSV_FILE
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tidy(results, Path(root).resolve().name).to_csv(tmp, index=False)
    os.replace(tmp, path)
    return path


def load(path: Path | str) -> pd.DataFrame:
    """A run's tidy table: ``path`` is a results folder, its ``results.csv`` or its ``results.json``."""
    path = Path(path)
    if path.is_dir():
        path = path / CSV_FILE if (path / CSV_FILE).is_file() else path / "results.json"
    if path.suffix == ".json":
        if not path.is_file():
            raise UserError(f"{path.parent} has no results.json (run darnn-bench run first)")
        return tidy(fmt.read_json(path), path.parent.resolve().name)
    if not path.is_file():
        raise UserError(f"no {path}")
    return pd.read_csv(path, dtype={"seed": str})
