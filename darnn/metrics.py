"""Segmentation metrics from one confusion matrix accumulated over all frames (detectron2-style evaluator).

Classes absent from both prediction and ground truth have IoU NaN and are left out of the mean;
``mean_iou`` averages over the classes that occur (background included).
"""
from __future__ import annotations

import warnings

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


def _batched_mean_iou(m: np.ndarray) -> np.ndarray:
    """(..., n, n) confusion matrices -> (...) mean IoU over the classes present in each."""
    with warnings.catch_warnings():  # a matrix with no class present has a NaN mean, said once by the caller
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(class_iou(m), axis=-1)


def class_iou(m: np.ndarray) -> np.ndarray:
    """(..., n, n) confusion matrices -> (..., n) per-class IoU (NaN for a class in neither truth nor prediction)."""
    tp = np.diagonal(m, axis1=-2, axis2=-1).astype(np.float64)
    union = m.sum(-2) + m.sum(-1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / np.where(union > 0, union, 1), np.nan)


def paired_bootstrap(a: np.ndarray, b: np.ndarray, samples: int = 2000, level: float = 0.95,
                     seed: int = 0, cls: int | None = None) -> dict:
    """Mean IoU (or, with ``cls``, that class's IoU) of method a minus method b, with a paired bootstrap
    interval over test videos.

    a, b: (S, V, n, n) per-video confusion matrices of S seeds (or (V, n, n) for one) on the same V
    videos (a and b may have different seed counts). Each of ``samples`` resamples draws V videos with
    replacement (the same draw for a and b and every seed) and, with several seeds, S seeds with
    replacement (the same draw for a and b when their seed counts agree: seed s of each is paired, as a
    DA-RNN fine-tuned from the FCN of its seed is), sums each drawn seed's matrices, and takes the
    difference of the two means over the drawn seeds; so the interval holds the seed-to-seed spread as well
    as the videos'. It is the resamples' central ``level`` percentile range (resamples where the class is
    absent from both are left out).
    Returns {"difference", "low", "high", "level", "samples", "videos", "seeds"}.
    """
    out = contrast_bootstrap([(1.0, a), (-1.0, b)], samples, level, seed, cls)
    out["difference"] = out.pop("value")
    return out


def contrast_bootstrap(terms: list[tuple[float, np.ndarray]], samples: int = 2000, level: float = 0.95,
                       seed: int = 0, cls: int | None = None) -> dict:
    """sum_i w_i x mean IoU (or class ``cls``'s IoU) of method i, with a paired bootstrap interval over the
    test videos and the seeds: ``paired_bootstrap`` for any number of methods. terms: [(w_i, (S_i, V, n, n) or (V, n, n)
    per-video confusion matrices)], all on the same V videos; e.g. [(1, a1), (-1, b1), (-1, a2), (1, b2)] is
    a's margin over b on one test set minus it on another set of the same videos.
    Returns {"value", "low", "high", "level", "samples", "videos", "seeds"}."""
    mats = []
    for _, m in terms:
        m = np.asarray(m, dtype=np.int64)
        mats.append(m[None] if m.ndim == 3 else m)
    if any(m.shape[1:] != mats[0].shape[1:] for m in mats):
        raise ValueError(f"paired bootstrap needs the same videos and classes: {[m.shape for m in mats]}")
    stat = _batched_mean_iou if cls is None else (lambda m: class_iou(m)[..., cls])
    v = mats[0].shape[1]
    weights = [float(w) for w, _ in terms]
    with np.errstate(invalid="ignore"):
        point = float(sum(w * np.mean(stat(m.sum(1))) for w, m in zip(weights, mats)))
    rng = np.random.default_rng(seed)
    seeds = [m.shape[0] for m in mats]
    paired = len(set(seeds)) == 1
    values = np.empty(samples)
    for start in range(0, samples, 256):  # chunks bound the (chunk, S, n, n) sums' memory
        counts = _draw_counts(rng, min(256, samples - start), v)
        # seeds drawn with replacement (none drawn for a single seed: the one-seed intervals are as before)
        shared = rng.integers(seeds[0], size=(len(counts), seeds[0])) if paired and seeds[0] > 1 else None
        total = 0.0
        for w, m in zip(weights, mats):
            with np.errstate(invalid="ignore"):
                per = stat(np.einsum("kv,svij->ksij", counts, m))  # (k, S): each seed's IoU in each resample
            if m.shape[0] > 1:
                idx = shared if shared is not None else rng.integers(m.shape[0], size=(len(counts), m.shape[0]))
                per = np.take_along_axis(per, idx, axis=1)
            total = total + w * per.mean(1)
        values[start:start + len(counts)] = total
    low, high = _percentile_interval(values, level)
    return {"value": point, "low": low, "high": high, "level": level, "samples": samples, "videos": int(v),
            "seeds": int(max(m.shape[0] for m in mats))}


def _draw_counts(rng: np.random.Generator, k: int, v: int) -> np.ndarray:
    """(k, V) how often each of V videos is drawn in each of k resamples of V videos with replacement."""
    return np.stack([np.bincount(r, minlength=v) for r in rng.integers(v, size=(k, v))])


def _percentile_interval(values: np.ndarray, level: float) -> tuple[float, float]:
    """The central ``level`` percentile range of the finite resampled values (NaN, NaN when none is)."""
    tail = 100 * (1 - level) / 2
    finite = values[np.isfinite(values)]
    low, high = np.percentile(finite, [tail, 100 - tail]) if finite.size else (np.nan, np.nan)
    return float(low), float(high)


def mean_precision_recall(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., C, 3) pooled (correct, predicted, true) counts -> (...) mean recall over the classes present
    and mean precision over those of them predicted (NaN where there are none)."""
    correct, pred, true = counts[..., 0], counts[..., 1], counts[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where((pred > 0) & (true > 0), correct / np.where(pred > 0, pred, 1), np.nan)
        r = np.where(true > 0, correct / np.where(true > 0, true, 1), np.nan)
    with warnings.catch_warnings():  # no class present (or predicted): NaN, not a warning per resample
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(p, axis=-1), np.nanmean(r, axis=-1)


def precision_recall_bootstrap(counts: np.ndarray, samples: int = 2000, level: float = 0.95, seed: int = 0,
                               minus: np.ndarray | None = None) -> dict:
    """Mean precision and recall over classes (Table 4's MEAN row) with a bootstrap interval over videos;
    with ``minus``, of the difference counts - minus on the same videos (paired: the same draws for both).

    counts, minus: (V, C, 3) per video and class the (correct, predicted, true) point counts. Each resample
    draws V videos with replacement and pools their counts before dividing, as the point estimate does.
    Returns {"precision": {"value", "low", "high"}, "recall": {...}, "level", "samples", "videos"}.
    """
    counts = np.asarray(counts, dtype=np.float64)
    if minus is not None and np.shape(minus) != counts.shape:
        raise ValueError(f"a paired bootstrap needs the same videos and classes: {counts.shape} vs {np.shape(minus)}")
    v = counts.shape[0]
    weights = _draw_counts(np.random.default_rng(seed), samples, v).astype(np.float64)  # (samples, V)

    def stat(c: np.ndarray, w: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        return mean_precision_recall(c.sum(0) if w is None else np.einsum("kv,vcx->kcx", w, c))

    with np.errstate(invalid="ignore"):  # a class nowhere predicted has no precision: left out of the mean
        point, boot = stat(counts, None), stat(counts, weights)
        if minus is not None:
            minus = np.asarray(minus, dtype=np.float64)
            point = tuple(x - y for x, y in zip(point, stat(minus, None)))
            boot = tuple(x - y for x, y in zip(boot, stat(minus, weights)))
    out = {"level": level, "samples": samples, "videos": int(v)}
    for name, value, b in zip(("precision", "recall"), point, boot):
        low, high = _percentile_interval(b, level)
        out[name] = {"value": float(value), "low": low, "high": high}
    return out
