"""Trainer checkpoints: one ``torch.save`` file of plain tensors and values, loaded with
``weights_only=True`` (no pickled code), written atomically (temporary file + rename).

Layout: ``{"format": FORMAT, "version": VERSION, "step", "model", "optimizer", "strategy", "camera",
"rng", "view_order", "views", "num_views", "scene_extent", "config"}`` (``config``: the train and
splat sections as JSON values, for the record). A file of another format or version
raises ``DataError`` before anything of a running trainer is touched.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from nbs_edge.errors import DataError
from nbs_edge.storage import atomic_write

FORMAT = "nbs-edge-splat-trainer"
VERSION = 1
REQUIRED = ("step", "model", "optimizer", "strategy", "camera", "rng", "view_order", "views", "scene_extent")


def write_checkpoint(state: dict[str, Any], path: str | Path, keep_previous: str | Path | None = None) -> Path:
    """Save ``state`` (tensors, dicts, lists, numbers, strings) to ``path`` atomically (temp + fsync + rename).

    ``keep_previous``: where the checkpoint being replaced is kept. StorageFullError when the disk is full
    (no temporary left behind, the old files untouched).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "version": VERSION, **state}
    return atomic_write(path, lambda f: torch.save(payload, f), keep_previous=keep_previous,
                        size_hint=_tensor_bytes(payload), what="checkpoint")


def _tensor_bytes(obj: Any) -> int:
    """Bytes of the tensors in a nested state (the bulk of a checkpoint file)."""
    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, dict):
        return sum(_tensor_bytes(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return sum(_tensor_bytes(v) for v in obj)
    return 0


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and check a checkpoint; DataError if missing, unreadable, foreign, of another version or incomplete."""
    path = Path(path)
    where = f"checkpoint {path}"
    if not path.is_file():
        raise DataError(f"{where}: file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for corrupt files
        raise DataError(f"{where}: cannot read ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise DataError(f"{where}: not an nbs-edge trainer checkpoint")
    if state.get("version") != VERSION:
        raise DataError(f"{where}: version {state.get('version')!r} is incompatible with this nbs-edge "
                        f"(expects version {VERSION})")
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise DataError(f"{where}: incomplete, missing {missing}")
    return state
