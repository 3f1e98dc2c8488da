"""3D semantic segmentation metrics exactly as the paper's supplement, eqs. 1-3:

    mIOU   = 1/N Σ_i TP_i / (TP_i + FP_i + FN_i)
    F-mIOU = 1/Σ_i n_i Σ_i n_i TP_i / (TP_i + FP_i + FN_i)      (n_i: ground-truth points of class i)
    mAcc   = 1/N Σ_i TP_i / (TP_i + FP_i)

over the N classes a protocol counts. A class is counted only if it occurs at all (in the ground
truth or the prediction: TP + FP + FN > 0); a ratio whose denominator is 0 is 0 (a class in the
ground truth that is never predicted has mAcc term 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


def confusion_matrix(gt: np.ndarray, pred: np.ndarray, n_classes: int) -> np.ndarray:
    """(K, K+1) point counts, rows = ground-truth class, columns = predicted class; gt in [0, K),
    pred in [0, K] where K means "no prediction" (it can only be missed, never hit)."""
    gt, pred = np.asarray(gt, np.int64), np.asarray(pred, np.int64)
    if gt.shape != pred.shape:
        raise ValueError(f"ground truth and prediction differ in length: {gt.shape} vs {pred.shape}")
    if gt.size and (gt.min() < 0 or gt.max() >= n_classes or pred.min() < 0 or pred.max() > n_classes):
        raise ValueError("class index out of range")
    width = n_classes + 1
    return np.bincount(gt * width + pred, minlength=n_classes * width).reshape(n_classes, width)


@dataclass(frozen=True)
class ClassScore:
    name: str
    iou: float
    precision: float  # TP / (TP + FP): the paper's per-class accuracy term
    tp: int
    fp: int
    fn: int

    @property
    def n_gt(self) -> int:
        return self.tp + self.fn


@dataclass(frozen=True)
class SegmentationScores:
    miou: float
    fmiou: float
    macc: float
    classes: list[ClassScore]  # the counted classes
    n_points: int  # evaluated ground-truth points

    def to_dict(self) -> dict:
        def finite(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "miou": finite(self.miou),
            "fmiou": finite(self.fmiou),
            "macc": finite(self.macc),
            "n_classes": len(self.classes),
            "n_points": self.n_points,
            "classes": [asdict(c) for c in self.classes],
        }


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return np.divide(num, den, out=np.zeros(num.shape, np.float64), where=den > 0)


def segmentation_scores(
    confusion: np.ndarray, names: Sequence[str], counted: np.ndarray | None = None
) -> SegmentationScores:
    """Scores of a (K, K+1) confusion matrix; ``counted`` (K,) bool narrows the classes averaged
    (default: all); classes that occur nowhere are never counted. NaN when no class is counted."""
    k = confusion.shape[0]
    if confusion.shape != (k, k + 1) or len(names) != k:
        raise ValueError(
            f"expected a (K, K+1) confusion matrix and K names, got {confusion.shape}, {len(names)}"
        )
    tp = np.diag(confusion[:, :k]).astype(np.int64)
    fp = confusion[:, :k].sum(axis=0) - tp
    fn = confusion.sum(axis=1) - tp
    use = (tp + fp + fn > 0) & (np.ones(k, bool) if counted is None else np.asarray(counted, bool))
    iou, precision = _ratio(tp, tp + fp + fn), _ratio(tp, tp + fp)
    n_gt = tp + fn
    nan = float("nan")
    miou = float(iou[use].mean()) if use.any() else nan
    macc = float(precision[use].mean()) if use.any() else nan
    fmiou = float((n_gt[use] * iou[use]).sum() / n_gt[use].sum()) if n_gt[use].sum() > 0 else nan
    classes = [
        ClassScore(names[i], float(iou[i]), float(precision[i]), int(tp[i]), int(fp[i]), int(fn[i]))
        for i in map(int, np.flatnonzero(use))
    ]
    return SegmentationScores(miou, fmiou, macc, classes, int(confusion.sum()))
