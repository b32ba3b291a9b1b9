"""SAM2 through onnxruntime: an image encoder and a prompt decoder, user-supplied ONNX files.

Expected signatures (the common community export of SAM2, e.g. "ONNX-SAM2-Segment-Anything"),
checked when the files are opened:

encoder  ``image`` [1, 3, 1024, 1024] float32: RGB in [0, 1] stretched to 1024 x 1024 and
         normalised by the ImageNet mean/std
      -> ``image_embed`` [1, 256, 64, 64], ``high_res_feats_0`` [1, 32, 256, 256],
         ``high_res_feats_1`` [1, 64, 128, 128]
decoder  ``image_embed``, ``high_res_feats_0``, ``high_res_feats_1`` (as above),
         ``point_coords`` [n, k, 2] float32 (x, y) in the 1024 x 1024 input frame,
         ``point_labels`` [n, k] float32 (1 positive, 0 negative, -1 padding),
         ``mask_input`` [n, 1, 256, 256] float32, ``has_mask_input`` [n] float32
      -> ``masks`` [n, 3 or 1, 256, 256] logits over the 1024 x 1024 input frame,
         ``iou_predictions`` [n, 3 or 1]

Automatic mode (``Sam2AutoMaskGenerator``): a ``points_per_side`` x ``points_per_side`` grid of
single-point prompts, ``points_per_batch`` prompts per decoder call; every candidate mask is kept
when its predicted IoU >= ``pred_iou_thresh`` and its stability score (IoU of the masks
thresholded at +-``stability_offset`` logits, computed on the 256 x 256 logits) >=
``stability_score_thresh``; then greedy mask NMS at ``nms_iou_thresh`` (IoU on 64 x 64 copies),
upsampling to the frame, the minimum-area filter, and ordering by decreasing area.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from nbs_edge.config import MaskConfig
from nbs_edge.priors.mask_ops import mask_nms, order_by_area
from nbs_edge.priors.onnx_model import TensorSpec, check_signature, describe, open_session
from nbs_edge.priors.views import PriorView

SIZE = 1024
LOWRES = 256
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)

FEATURES = [
    TensorSpec("image_embed", (1, 256, 64, 64)),
    TensorSpec("high_res_feats_0", (1, 32, 256, 256)),
    TensorSpec("high_res_feats_1", (1, 64, 128, 128)),
]
ENCODER_INPUTS = [TensorSpec("image", (1, 3, SIZE, SIZE))]
DECODER_INPUTS = [
    *FEATURES,
    TensorSpec("point_coords", (None, None, 2)),
    TensorSpec("point_labels", (None, None)),
    TensorSpec("mask_input", (None, 1, LOWRES, LOWRES)),
    TensorSpec("has_mask_input", (None,)),
]
DECODER_OUTPUTS = [TensorSpec("masks", (None, None, LOWRES, LOWRES)), TensorSpec("iou_predictions", (None, None))]


@dataclass(frozen=True, eq=False)
class Sam2Embedding:
    """Encoder outputs of one image and the frame size (H, W) they belong to."""

    features: dict[str, np.ndarray]
    shape: tuple[int, int]


class Sam2Onnx:
    """The encoder/decoder pair, opened and checked at construction."""

    def __init__(self, cfg: MaskConfig) -> None:
        self.cfg = cfg
        self.encoder = open_session(cfg.encoder_path, cfg.providers, "priors.masks (SAM2 encoder)",
                                    describe(ENCODER_INPUTS, FEATURES))
        check_signature(self.encoder, cfg.encoder_path or "", "priors.masks (SAM2 encoder)", ENCODER_INPUTS, FEATURES)
        self.decoder = open_session(cfg.decoder_path, cfg.providers, "priors.masks (SAM2 decoder)",
                                    describe(DECODER_INPUTS, DECODER_OUTPUTS))
        check_signature(self.decoder, cfg.decoder_path or "", "priors.masks (SAM2 decoder)",
                        DECODER_INPUTS, DECODER_OUTPUTS)
        self._last: tuple[Any, Sam2Embedding] | None = None

    def encode(self, rgb: np.ndarray) -> Sam2Embedding:
        """Run the encoder on an RGB uint8 image [H, W, 3] (the last image's result is reused)."""
        key = (rgb.shape, hashlib.blake2b(np.ascontiguousarray(rgb).tobytes(), digest_size=16).digest())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        emb = self._encode(rgb)
        self._last = (key, emb)
        return emb

    def _encode(self, rgb: np.ndarray) -> Sam2Embedding:
        img = cv2.resize(rgb.astype(np.float32) / 255.0, (SIZE, SIZE), interpolation=cv2.INTER_LINEAR)
        x = ((img - MEAN) / STD).transpose(2, 0, 1)[None].astype(np.float32)
        outs = self.encoder.run([s.name for s in FEATURES], {"image": x})
        return Sam2Embedding({s.name: o for s, o in zip(FEATURES, outs, strict=True)}, rgb.shape[:2])

    def decode(self, emb: Sam2Embedding, points_uv: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prompt the decoder with n prompts of k points each.

        points_uv: [n, k, 2] pixel coordinates (u, v) in the frame; labels: [n, k] (1, 0 or -1).
        Returns low-res logits [n, c, 256, 256] over the frame (stretched) and IoU predictions [n, c].
        """
        H, W = emb.shape
        pts = np.asarray(points_uv, np.float32).reshape(-1, np.shape(points_uv)[-2], 2)
        n = pts.shape[0]
        coords = pts * np.array([SIZE / W, SIZE / H], np.float32)
        feeds = dict(emb.features)
        feeds.update(
            point_coords=coords,
            point_labels=np.asarray(labels, np.float32).reshape(n, -1),
            mask_input=np.zeros((n, 1, LOWRES, LOWRES), np.float32),
            has_mask_input=np.zeros(n, np.float32),
        )
        logits, iou = self.decoder.run(["masks", "iou_predictions"], feeds)
        return np.asarray(logits, np.float32), np.asarray(iou, np.float32)

    @staticmethod
    def upsample(logits: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Low-res logits [..., 256, 256] to masks [..., H, W] bool at the frame size."""
        H, W = shape
        flat = logits.reshape(-1, LOWRES, LOWRES)
        out = np.empty((flat.shape[0], H, W), bool)
        for i, lg in enumerate(flat):  # cv2.resize takes at most 512 channels; masks are few
            out[i] = cv2.resize(lg, (W, H), interpolation=cv2.INTER_LINEAR) > 0
        return out.reshape(*logits.shape[:-2], H, W)


def stability_score(logits: np.ndarray, offset: float) -> np.ndarray:
    """SAM's stability score of mask logits [..., h, w]: |logit > +offset| / |logit > -offset|."""
    inter = (logits > offset).sum(axis=(-1, -2))
    union = (logits > -offset).sum(axis=(-1, -2))
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def point_grid(n_per_side: int, shape: tuple[int, int]) -> np.ndarray:
    """Prompt points [n^2, 2] (u, v) at the centres of an n x n grid over an image of shape (H, W)."""
    H, W = shape
    c = (np.arange(n_per_side) + 0.5) / n_per_side
    u, v = np.meshgrid(c * W, c * H)
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def _downsample(masks: np.ndarray, factor: int = 4) -> np.ndarray:
    n, h, w = masks.shape
    return masks.reshape(n, h // factor, factor, w // factor, factor).mean(axis=(2, 4)) >= 0.5


class Sam2AutoMaskGenerator:
    """MaskGenerator: SAM2 automatic mode over a point grid (see module doc)."""

    def __init__(self, cfg: MaskConfig, model: Sam2Onnx | None = None) -> None:
        self.cfg = cfg
        self.model = model or Sam2Onnx(cfg)

    @classmethod
    def from_config(cls, cfg: Any, context: dict | None = None) -> Sam2AutoMaskGenerator:
        return cls(cfg.priors.masks)

    def candidates(self, emb: Sam2Embedding) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Filtered candidates: logits [N, 256, 256], predicted IoU [N], stability [N]."""
        cfg = self.cfg
        points = point_grid(cfg.points_per_side, emb.shape)
        kept_logits, kept_iou, kept_stab = [], [], []
        for i in range(0, len(points), cfg.points_per_batch):
            batch = points[i:i + cfg.points_per_batch, None, :]
            logits, iou = self.model.decode(emb, batch, np.ones(batch.shape[:2], np.float32))
            logits = logits.reshape(-1, LOWRES, LOWRES)
            iou = iou.reshape(-1)
            stab = stability_score(logits, cfg.stability_offset)
            keep = (iou >= cfg.pred_iou_thresh) & (stab >= cfg.stability_score_thresh)
            kept_logits.append(logits[keep])
            kept_iou.append(iou[keep])
            kept_stab.append(stab[keep])
        return (np.concatenate(kept_logits), np.concatenate(kept_iou), np.concatenate(kept_stab))

    def generate(self, view: PriorView) -> np.ndarray:
        emb = self.model.encode(view.rgb)
        logits, iou, _ = self.candidates(emb)
        if logits.shape[0] == 0:
            return np.zeros((0, *view.shape), bool)
        keep = mask_nms(_downsample(logits > 0), iou, self.cfg.nms_iou_thresh)
        masks = self.model.upsample(logits[keep], view.shape)
        return order_by_area(masks, self.cfg.min_area_px)
