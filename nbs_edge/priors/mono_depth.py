"""Monocular depth: the interface, an onnxruntime implementation and a model-free fallback.

``OnnxMonoDepth`` runs a user-supplied Depth Anything V2 or Metric3D-style ONNX file:

- input: one float32 (or float16) tensor ``[1, 3, H_in, W_in]``, RGB scaled to [0, 1] then
  normalised by ``mean``/``std`` (config); ``input_size`` = (W_in, H_in). Fixed model dims must
  equal the config's; dynamic dims take the config's values.
- output (``output_name``, default the first): ``[1, H_o, W_o]`` or ``[1, 1, H_o, W_o]``.
  ``output_kind`` says what it holds: ``relative_inverse`` (Depth Anything V2: disparity up to an
  affine map) or ``metric`` (Metric3D, DA-V2 metric: metres).
- ``resize``: ``stretch`` to the input size (Depth Anything) or ``letterbox`` (keep the aspect,
  pad with ``pad_value``; Metric3D); the prediction is cropped back and resized to the frame.
- ``canonical_focal_px``: Metric3D predicts depth for a canonical focal length (1000 px): the
  output is multiplied by fx_input / canonical_focal_px.

Defaults are Depth Anything V2's (518 x 518, ImageNet mean/std, relative inverse depth);
``METRIC3D_DEFAULTS`` holds Metric3D v2's for ``[priors.mono_depth]``.

``FallbackMonoDepth`` needs no model: the sensor depth with its holes filled from the nearest
valid pixel and an edge-preserving (bilateral) smoothing, output kind ``metric``. It keeps the
pipeline running; per-mask alignment then mostly reproduces the sensor depth.

Any object with ``output_kind`` and ``predict(view)`` plugs in (the sims' monocular simulator).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np
from scipy import ndimage

from nbs_edge.config import MonoDepthConfig
from nbs_edge.errors import DataError
from nbs_edge.priors.alignment import MonoKind
from nbs_edge.priors.onnx_model import (
    ModelFileError,
    TensorSpec,
    check_signature,
    describe,
    input_dtype,
    open_session,
)
from nbs_edge.priors.views import PriorView

METRIC3D_DEFAULTS: dict[str, Any] = {
    "type": "onnx",
    "input_size": (1064, 616),
    "mean": (0.485, 0.456, 0.406),
    "std": (0.229, 0.224, 0.225),
    "output_kind": "metric",
    "resize": "letterbox",
    "canonical_focal_px": 1000.0,
}


@runtime_checkable
class MonoDepth(Protocol):
    """Monocular depth for one view."""

    output_kind: MonoKind

    def predict(self, view: PriorView) -> np.ndarray:
        """Depth-like map [H, W] float32 at the view's size, of kind ``output_kind``."""
        ...


class OnnxMonoDepth:
    """Depth Anything V2 / Metric3D-style ONNX model through onnxruntime (CPU or CUDA)."""

    def __init__(self, cfg: MonoDepthConfig) -> None:
        self.cfg = cfg
        self.output_kind: MonoKind = cfg.output_kind
        w_in, h_in = cfg.input_size
        self.input_size = (int(w_in), int(h_in))
        what = "priors.mono_depth"
        in_spec = TensorSpec(None, (1, 3, h_in, w_in))
        expected = describe([in_spec], [TensorSpec(cfg.output_name, (1, None, None))]) + " or [1, 1, ?, ?]"
        self.session = open_session(cfg.model_path, cfg.providers, what, expected)
        outputs = self.session.get_outputs()
        out = next((o for o in outputs if o.name == cfg.output_name), None) if cfg.output_name else outputs[0]
        if out is None:
            raise ModelFileError(f"{what}: {cfg.model_path}: no output named '{cfg.output_name}'; expected {expected};"
                                 f" outputs are {', '.join(o.name for o in outputs)}")
        out_spec = TensorSpec(out.name, (1, 1, None, None) if len(out.shape) == 4 else (1, None, None))
        check_signature(self.session, cfg.model_path or "", what, [in_spec], [out_spec])
        out_name = out.name
        self.input_name = self.session.get_inputs()[0].name
        self.output_name = out_name
        self._dtype = input_dtype(self.session, self.input_name)

    @classmethod
    def from_config(cls, cfg: Any, context: dict | None = None) -> OnnxMonoDepth:
        return cls(cfg.priors.mono_depth)

    @property
    def providers(self) -> list[str]:
        return list(self.session.get_providers())

    def _preprocess(self, rgb: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int], float, float]:
        """Network input [1, 3, H_in, W_in], the content box (x0, y0, w, h) and scale factors (sx, sy)."""
        H, W = rgb.shape[:2]
        w_in, h_in = self.input_size
        img = rgb.astype(np.float32) / 255.0
        if self.cfg.resize == "stretch":
            box = (0, 0, w_in, h_in)
            net = cv2.resize(img, (w_in, h_in), interpolation=cv2.INTER_CUBIC)
        else:
            scale = min(w_in / W, h_in / H)
            w, h = max(1, round(W * scale)), max(1, round(H * scale))
            x0, y0 = (w_in - w) // 2, (h_in - h) // 2
            box = (x0, y0, w, h)
            net = np.empty((h_in, w_in, 3), np.float32)
            net[:] = np.asarray(self.cfg.pad_value, np.float32)
            net[y0:y0 + h, x0:x0 + w] = cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)
        net = (net - np.asarray(self.cfg.mean, np.float32)) / np.asarray(self.cfg.std, np.float32)
        return net.transpose(2, 0, 1)[None].astype(self._dtype), box, box[2] / W, box[3] / H

    def predict(self, view: PriorView) -> np.ndarray:
        H, W = view.shape
        x, (x0, y0, w, h), sx, sy = self._preprocess(view.rgb)
        out = self.session.run([self.output_name], {self.input_name: x})[0]
        pred = np.asarray(out, dtype=np.float32).reshape(out.shape[-2:])
        ho, wo = pred.shape
        w_in, h_in = self.input_size
        fx0, fy0 = wo / w_in, ho / h_in  # output may be at another resolution than the input
        crop = pred[round(y0 * fy0):round((y0 + h) * fy0), round(x0 * fx0):round((x0 + w) * fx0)]
        if crop.size == 0:
            raise DataError(f"priors.mono_depth: model output {pred.shape} too small for the frame {W}x{H}")
        depth = cv2.resize(crop, (W, H), interpolation=cv2.INTER_LINEAR)
        if self.cfg.canonical_focal_px:
            focal_in = 0.5 * (view.camera.fx * sx + view.camera.fy * sy)
            depth = depth * np.float32(focal_in / self.cfg.canonical_focal_px)
        return depth.astype(np.float32)


class FallbackMonoDepth:
    """No model: sensor depth, holes filled from the nearest valid pixel, then bilateral-smoothed.

    The bilateral filter (depth sigma ``fallback_sigma_m``) smooths noise without blurring across
    depth edges. A frame without any sensor depth gives zeros (alignment reports it).
    """

    output_kind: MonoKind = "metric"

    def __init__(self, cfg: MonoDepthConfig | None = None) -> None:
        self.cfg = cfg or MonoDepthConfig(type="fallback")

    @classmethod
    def from_config(cls, cfg: Any, context: dict | None = None) -> FallbackMonoDepth:
        return cls(cfg.priors.mono_depth)

    def predict(self, view: PriorView) -> np.ndarray:
        return fill_and_smooth(view.depth, self.cfg.fallback_sigma_m, self.cfg.fallback_sigma_px)


def fill_holes_nearest(depth: np.ndarray) -> np.ndarray:
    """Depth [H, W] with every 0 replaced by the nearest non-zero pixel's value (zeros if none)."""
    holes = depth <= 0
    if not holes.any() or holes.all():
        return depth.astype(np.float32, copy=True)
    idx = ndimage.distance_transform_edt(holes, return_distances=False, return_indices=True)
    return depth[tuple(idx)].astype(np.float32)


def fill_and_smooth(depth: np.ndarray, sigma_m: float, sigma_px: float) -> np.ndarray:
    """Hole-filled, edge-preserving smoothed depth [H, W] float32 (see FallbackMonoDepth)."""
    filled = fill_holes_nearest(np.asarray(depth, dtype=np.float32))
    if not np.any(filled > 0):
        return filled
    d = int(2 * round(2 * sigma_px) + 1)
    return cv2.bilateralFilter(filled, d, float(sigma_m), float(sigma_px))


def make_mono_depth(cfg: MonoDepthConfig, twin: MonoDepth | None = None) -> MonoDepth:
    """The configured monocular depth: ``onnx``, ``fallback``, ``sim`` (the twin's simulated model),
    ``auto`` (the twin's when there is one, else fallback)."""
    if cfg.type == "onnx":
        return OnnxMonoDepth(cfg)
    if cfg.type == "fallback" or (cfg.type == "auto" and twin is None):
        return FallbackMonoDepth(cfg)
    if twin is None:
        from nbs_edge.errors import ConfigError

        raise ConfigError("priors.mono_depth.type = 'sim': only a twin rig simulates monocular depth (camera.type "
                          "'sim', or a replayed capture with /gt topics); use 'auto', 'fallback' or 'onnx'")
    return twin
