"""Segmentation metrics from one confusion matrix accumulated over all frames (detectron2-style evaluator).

Classes absent from both prediction and ground truth have IoU NaN and are left out of the mean;
``mean_iou`` averages over the classes that occur (background included).
"""
from __future__ import annotations

import numpy as np


class ConfusionMatrix:
    """rows: ground truth, columns: prediction, classes 0..n-1; labels outside (e.g. 255) are ignored."""

    def __init__(self, num_classes: int):
        self.n = num_classes
        self.matrix = np.zeros((num_classes, num_classes), dtype=np.int64)

    def update(self, truth: np.ndarray, pred: np.ndarray, mask: np.ndarray | None = None) -> None:
        t, p = np.asarray(truth).reshape(-1).astype(np.int64), np.asarray(pred).reshape(-1).astype(np.int64)
        keep = (t >= 0) & (t < self.n) & (p >= 0) & (p < self.n)
        if mask is not None:
            keep &= np.asarray(mask).reshape(-1).astype(bool)
        self.matrix += np.bincount(t[keep] * self.n + p[keep], minlength=self.n ** 2).reshape(self.n, self.n)

    def iou(self) -> np.ndarray:
        """(n,) TP / (TP + FP + FN); NaN for a class in neither truth nor prediction."""
        tp = np.diag(self.matrix).astype(np.float64)
        union = self.matrix.sum(0) + self.matrix.sum(1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(union > 0, tp / union, np.nan)

    def mean_iou(self) -> float:
        iou = self.iou()
        return float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")

    def pixel_accuracy(self) -> float:
        total = self.matrix.sum()
        return float(np.trace(self.matrix) / total) if total else float("nan")
