"""Opening user-supplied ONNX models: providers, and signature checks at start-up.

Every problem (file missing, not ONNX, wrong inputs or outputs) raises ``ModelFileError`` at
construction, naming the file and the signature the caller expects, never on the first frame.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nbs_edge.errors import ConfigError, DeviceInitError, import_extra

log = logging.getLogger(__name__)

FLOAT_TYPES = ("tensor(float)", "tensor(float16)")


class ModelFileError(DeviceInitError, ConfigError):
    """A model file is missing, is not ONNX, or its signature is not the one expected.

    Also a ConfigError: found only at run time, but a restart cannot mend it, so the run exits 2 and
    systemd's ``RestartPreventExitStatus=2`` ends the restart loop (lifecycle.run_main)."""


@dataclass(frozen=True)
class TensorSpec:
    """An expected input or output: name (None = any), shape (int = fixed, None = any), dtypes."""

    name: str | None
    shape: tuple[int | None, ...]
    dtypes: tuple[str, ...] = FLOAT_TYPES

    def describe(self) -> str:
        dims = ", ".join("?" if d is None else str(d) for d in self.shape)
        return f"{self.name or '<any>'} [{dims}] {'|'.join(t[7:-1] for t in self.dtypes)}"


def describe(inputs: Sequence[TensorSpec], outputs: Sequence[TensorSpec]) -> str:
    return f"inputs ({'; '.join(s.describe() for s in inputs)}) -> outputs ({'; '.join(s.describe() for s in outputs)})"


def import_onnxruntime(what: str) -> Any:
    """The onnxruntime module (the ``[onnx]`` extra); MissingExtraError naming it when absent."""
    return import_extra("onnxruntime", what, "onnxruntime", "onnx")


def resolve_providers(requested: Sequence[str], what: str) -> list[str]:
    """Keep the requested execution providers that this onnxruntime has, CPU always last.

    A requested provider that is absent (CUDA on a CPU-only install) is dropped with a warning.
    """
    ort = import_onnxruntime(what)

    available = set(ort.get_available_providers())
    out = []
    for p in requested:
        if p in available:
            if p not in out:
                out.append(p)
        else:
            log.warning("%s: execution provider %s is not available (have %s); falling back to CPU",
                        what, p, ", ".join(sorted(available)))
    if "CPUExecutionProvider" not in out:
        out.append("CPUExecutionProvider")
    return out


def open_session(path: str | Path | None, providers: Sequence[str], what: str, expected: str) -> Any:
    """An onnxruntime InferenceSession for ``path``; ModelFileError naming the file and ``expected``."""
    if path is None:
        raise ModelFileError(f"{what}: no model file configured; expected an ONNX file with {expected}")
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"{what}: model file {p} does not exist; expected an ONNX file with {expected}")
    ort = import_onnxruntime(what)
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(p), sess_options=opts, providers=resolve_providers(providers, what))
    except Exception as exc:  # onnxruntime raises its own pybind exception types
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f"{what}: {p} is not a loadable ONNX model ({first}); expected {expected}") from None


def _dims(shape: Sequence[Any]) -> tuple[int | None, ...]:
    return tuple(d if isinstance(d, int) and d > 0 else None for d in shape)


def check_signature(
    session: Any,
    path: str | Path,
    what: str,
    inputs: Sequence[TensorSpec],
    outputs: Sequence[TensorSpec],
    *,
    exact_inputs: bool = True,
) -> dict[str, tuple[int | None, ...]]:
    """Check a session's inputs (by name, or by position when a spec has no name) and outputs.

    Fixed dims in the model must equal the spec's fixed dims; dynamic dims are accepted. Returns
    {name: model shape} of the matched tensors. Raises ModelFileError describing both signatures.
    """
    expected = describe(inputs, outputs)
    got_in = {a.name: a for a in session.get_inputs()}
    got_out = {a.name: a for a in session.get_outputs()}
    have = describe(
        [TensorSpec(a.name, _dims(a.shape), (a.type,)) for a in session.get_inputs()],
        [TensorSpec(a.name, _dims(a.shape), (a.type,)) for a in session.get_outputs()],
    )

    def fail(problem: str) -> ModelFileError:
        return ModelFileError(f"{what}: {path}: {problem}; expected {expected}; the model has {have}")

    if exact_inputs and len(got_in) != len(inputs):
        raise fail(f"{len(got_in)} inputs instead of {len(inputs)}")
    matched: dict[str, tuple[int | None, ...]] = {}
    for kind, specs, got in (("input", inputs, got_in), ("output", outputs, got_out)):
        ordered = list(got.values())
        for i, spec in enumerate(specs):
            if spec.name is None:
                if i >= len(ordered):
                    raise fail(f"missing {kind} #{i}")
                arg = ordered[i]
            elif spec.name in got:
                arg = got[spec.name]
            else:
                raise fail(f"no {kind} named '{spec.name}'")
            shape = _dims(arg.shape)
            if len(arg.shape) != len(spec.shape):
                raise fail(f"{kind} '{arg.name}' has rank {len(arg.shape)} instead of {len(spec.shape)}")
            for axis, (want, dim) in enumerate(zip(spec.shape, shape, strict=True)):
                if want is not None and dim is not None and want != dim:
                    raise fail(f"{kind} '{arg.name}' has size {dim} on axis {axis} instead of {want}")
            if arg.type not in spec.dtypes:
                raise fail(f"{kind} '{arg.name}' has type {arg.type}")
            matched[arg.name] = shape
    return matched


def input_dtype(session: Any, name: str):
    """numpy dtype of a float input (float32 or float16)."""
    import numpy as np

    arg = next(a for a in session.get_inputs() if a.name == name)
    return np.float16 if arg.type == "tensor(float16)" else np.float32
