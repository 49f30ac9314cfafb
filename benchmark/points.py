"""Table 4's figures from ``results.json``'s ``mapping``: 3D point counts per fused video and class, and the
mean precision and recall with their bootstrap interval over the videos (``darnn.metrics``)."""
from __future__ import annotations

import numpy as np

from darnn.metrics import precision_recall_bootstrap


def object_classes(results: dict) -> list[str]:
    """The classes Table 4 scores: those with reference points in some fused video (renders' mesh points have
    no background; RGB-D Scenes' labelled clouds do, and the paper scores it)."""
    scored = {c for scenes in (results.get("mapping") or {}).values() for st in scenes.values()
              for c, pc in st.get("points_3d", {}).get("per_class", {}).items() if pc.get("points")}
    return [c for c in results["classes"] if c in scored or (c != "background" and not scored)]


def _counts(pc: dict) -> tuple[float, float]:
    """(correct, predicted) points of one class on one video. Stats written before the counts were
    recorded give them back from precision and recall, except the predictions of a class with no correct
    point (precision 0), which that form cannot recover."""
    if "predicted" in pc:
        return float(pc["correct"]), float(pc["predicted"])
    tp = pc["recall"] * pc["points"]
    return tp, (tp / pc["precision"] if pc["precision"] == pc["precision"] and pc["precision"] > 0 else 0.0)


def point_counts(scenes: dict, classes: list[str]) -> np.ndarray:
    """(V, C, 3) (correct, predicted, true) 3D point counts per fused video (``results["mapping"][poses]``,
    videos in its order) and class."""
    out = np.zeros((len(scenes), len(classes), 3))
    for v, st in enumerate(scenes.values()):
        for c, cls in enumerate(classes):
            pc = st.get("points_3d", {}).get("per_class", {}).get(cls)
            if pc and pc["points"]:
                out[v, c] = (*_counts(pc), pc["points"])
    return out


def scored_mapping(results: dict) -> dict:
    """``results["mapping"]`` where its videos were scored at reference points (a dataset without them, such as
    the authors' RGB-D Scene release, which has no labelled clouds, is mapped but has no Table 4)."""
    return {p: scenes for p, scenes in (results.get("mapping") or {}).items()
            if any("points_3d" in st for st in scenes.values())}


def points_intervals(results: dict) -> dict:
    """Per pose source: Table 4's mean precision and recall with a 95% bootstrap interval over the fused videos."""
    classes = object_classes(results)
    return {p: precision_recall_bootstrap(point_counts(scenes, classes)) for p, scenes in scored_mapping(results).items()}


def parse_source(source: str) -> tuple[str, str, int]:
    """A Table 4 map source ("gt", "icp", "gt+bayes", "gt+every4") as (poses, label fusion rule, label every K)."""
    poses, _, option = source.partition("+")
    return poses, "bayes" if option == "bayes" else "average", int(option[5:]) if option.startswith("every") else 1


def source_text(source: str) -> str:
    """A Table 4 map source as words: "gt" -> "gt poses", "gt+bayes" -> "gt poses, Bayesian fusion",
    "gt+every4" -> "gt poses, labels every 4th frame"."""
    poses, rule, every = parse_source(source)
    if rule == "bayes":
        return f"{poses} poses, Bayesian fusion"
    if every > 1:
        return f"{poses} poses, labels every {_ordinal(every)} frame"
    return f"{poses} poses"


def _ordinal(k: int) -> str:
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix}"


def ablation_comparisons(results: dict) -> dict:
    """{ablation source: Table 4's mean precision and recall of that map minus the dataset-pose map ("gt"),
    with a paired bootstrap interval over the videos both mapped} for the "gt+..." sources (Bayesian label
    fusion, labels every K-th frame)."""
    mapping = scored_mapping(results)
    if "gt" not in mapping:
        return {}
    classes = object_classes(results)
    out = {}
    for source in mapping:
        if source.startswith("gt+"):
            both = [s for s in mapping["gt"] if s in mapping[source]]
            pick = lambda src: point_counts({s: mapping[src][s] for s in both}, classes)  # noqa: E731
            out[source] = precision_recall_bootstrap(pick(source), minus=pick("gt"))
    return out


def map_iou_2d(scenes: dict) -> float | None:
    """Mean over the fused videos of the map's 2D mean IoU read back into their frames (``map_labels_2d``)."""
    v = [st["map_labels_2d"]["mean_iou"] for st in scenes.values() if st.get("map_labels_2d")]
    return float(np.mean(v)) if v else None


def class_precision_recall(scenes: dict, classes: list[str]) -> dict[str, tuple[float | None, float]]:
    """{class: (precision or None when never predicted, recall)} pooled over the fused videos, for the
    classes they contain."""
    out = {}
    for cls, (tp, pred, true) in zip(classes, point_counts(scenes, classes).sum(0)):
        if true:
            out[cls] = (tp / pred if pred else None, tp / true)
    return out
