"""Tactile depth: gel image -> radial depth along every fisheye ray (the DenseTact network).

``OnnxTactileDepth`` runs the user-supplied ONNX file ``tactile.depth_model_path``:

- inputs: the contact image ``[1, 3, H_in, W_in]`` float32/float16, RGB scaled to [0, 1]; a model
  with a second input of the same shape also gets the no-contact reference image there.
- output (the first): ``[1, 1, H_o, W_o]`` or ``[1, H_o, W_o]``, radial depth in units of
  ``tactile.depth_model_output_scale`` metres.
- fixed model sizes: the frame is resized to them and the output back to the frame; dynamic
  sizes take the frame as it is.

Its signature is checked when it is opened (``ModelFileError`` naming the file and the expected
signature), never on the first touch. Without a model a twin plugs in its simulated network
(any object with ``needs_reference`` and ``predict(frame, reference)``); a real sensor without a
model is a ``ConfigError`` naming ``tactile.depth_model_path``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from nbs_edge.config import TactileConfig
from nbs_edge.errors import ConfigError, DataError
from nbs_edge.hal.readings import TactileFrame
from nbs_edge.priors.onnx_model import (
    ModelFileError,
    TensorSpec,
    check_signature,
    describe,
    input_dtype,
    open_session,
)
from nbs_edge.touch.frames import check_radial_depth, check_tactile_frame

WHAT = "tactile.depth_model_path"


@runtime_checkable
class TactileDepth(Protocol):
    """Radial depth of one tactile frame."""

    needs_reference: bool

    def predict(self, frame: TactileFrame, reference: TactileFrame | None = None) -> np.ndarray:
        """Radial depth [H, W] float32 metres along the frame's fisheye rays (0 = no reading)."""
        ...


def _expected(two_inputs: bool | None) -> str:
    image = TensorSpec("image", (1, 3, None, None))
    refs = [TensorSpec("reference", (1, 3, None, None))] if two_inputs else []
    text = describe([image, *refs], [TensorSpec("radial_depth", (1, 1, None, None))]) + " or [1, ?, ?]"
    return text + ("" if two_inputs is not None else " (a second input of the image's shape takes the reference)")


class OnnxTactileDepth:
    """A DenseTact depth network through onnxruntime (see the module docstring)."""

    def __init__(self, path: str, output_scale: float = 1.0, providers: list[str] | None = None) -> None:
        self.path = path
        self.output_scale = float(output_scale)
        self.session = open_session(path, providers or ["CPUExecutionProvider"], WHAT, _expected(None))
        inputs = self.session.get_inputs()
        if len(inputs) not in (1, 2):
            raise ModelFileError(f"{WHAT}: {path}: {len(inputs)} inputs instead of 1 or 2; expected {_expected(None)}")
        self.needs_reference = len(inputs) == 2
        image_spec = TensorSpec(None, (1, 3, None, None))
        out = self.session.get_outputs()[0]
        out_spec = TensorSpec(None, (1, 1, None, None) if len(out.shape) == 4 else (1, None, None))
        check_signature(self.session, path, WHAT, [image_spec] * len(inputs), [out_spec])
        shapes = [tuple(d if isinstance(d, int) and d > 0 else None for d in a.shape) for a in inputs]
        if self.needs_reference and any(a is not None and b is not None and a != b
                                        for a, b in zip(shapes[0], shapes[1], strict=True)):
            raise ModelFileError(f"{WHAT}: {path}: the reference input {shapes[1]} differs from the image input "
                                 f"{shapes[0]}; expected {_expected(True)}")
        h, w = shapes[0][2], shapes[0][3]
        self.input_size = (w, h) if h is not None and w is not None else None  # (W_in, H_in) or the frame's
        self.input_names = [a.name for a in inputs]
        self.output_name = out.name
        self._dtype = input_dtype(self.session, self.input_names[0])

    @classmethod
    def from_config(cls, tactile: TactileConfig) -> OnnxTactileDepth:
        if tactile.depth_model_path is None:
            raise ConfigError(f"{WHAT}: not set")
        return cls(tactile.depth_model_path, tactile.depth_model_output_scale, tactile.depth_model_providers)

    def _tensor(self, frame: TactileFrame) -> np.ndarray:
        img = frame.image if frame.image.ndim == 3 else np.repeat(frame.image[..., None], 3, axis=2)
        x = img.astype(np.float32) / 255.0
        if self.input_size is not None and self.input_size != (img.shape[1], img.shape[0]):
            x = cv2.resize(x, self.input_size, interpolation=cv2.INTER_AREA)
        return x.transpose(2, 0, 1)[None].astype(self._dtype)

    def predict(self, frame: TactileFrame, reference: TactileFrame | None = None) -> np.ndarray:
        camera = check_tactile_frame(frame)
        feeds = {self.input_names[0]: self._tensor(frame)}
        if self.needs_reference:
            if reference is None:
                raise DataError(f"{WHAT}: {self.path} needs the no-contact reference image; none given")
            check_tactile_frame(reference, camera)
            feeds[self.input_names[1]] = self._tensor(reference)
        out = np.asarray(self.session.run([self.output_name], feeds)[0], dtype=np.float32)
        pred = out.reshape(out.shape[-2:]) * np.float32(self.output_scale)
        if pred.shape != (camera.height, camera.width):
            pred = cv2.resize(pred, (camera.width, camera.height), interpolation=cv2.INTER_LINEAR)
        return check_radial_depth(pred, camera, frame.provenance.device_id, f"depth model output ({self.path})")


def make_tactile_depth(tactile: TactileConfig, simulated: TactileDepth | None = None) -> TactileDepth:
    """The configured model; else the twin's simulated network; else ConfigError (a real sensor needs a model)."""
    if tactile.depth_model_path is not None:
        return OnnxTactileDepth.from_config(tactile)
    if simulated is not None:
        return simulated
    raise ConfigError(f"{WHAT}: the '{tactile.type}' tactile sensor '{tactile.id}' needs a DenseTact depth model "
                      f"(an ONNX file, {_expected(None)}); none is configured")
