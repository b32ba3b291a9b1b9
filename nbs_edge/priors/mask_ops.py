"""Operations every mask generator shares: ordering by area, pairwise IoU, greedy NMS."""

from __future__ import annotations

import numpy as np


def order_by_area(masks: np.ndarray, min_area: int = 0) -> np.ndarray:
    """Masks [M, H, W] with those below ``min_area`` pixels dropped, sorted by decreasing area."""
    areas = masks.reshape(masks.shape[0], -1).sum(axis=1)
    keep = np.flatnonzero(areas >= max(min_area, 1))
    keep = keep[np.argsort(-areas[keep], kind="stable")]
    return masks[keep]


def mask_iou(masks: np.ndarray) -> np.ndarray:
    """Pairwise IoU [N, N] of masks [N, h, w] (bool), by one matrix product."""
    a = masks.reshape(masks.shape[0], -1).astype(np.float32)
    inter = a @ a.T
    area = a.sum(axis=1)
    union = area[:, None] + area[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)


def mask_nms(masks: np.ndarray, scores: np.ndarray, iou_thresh: float) -> np.ndarray:
    """Greedy mask NMS: indices of kept masks [K], best score first.

    masks: [N, h, w] bool (a low-resolution copy is enough); scores: [N].
    A mask is dropped when its IoU with an already kept, better-scored mask exceeds ``iou_thresh``.
    """
    order = np.argsort(-np.asarray(scores), kind="stable")
    if order.size == 0:
        return order
    iou = mask_iou(masks[order])
    suppressed = np.zeros(order.size, bool)
    keep = []
    for i in range(order.size):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > iou_thresh
    return order[np.asarray(keep, dtype=np.intp)]
