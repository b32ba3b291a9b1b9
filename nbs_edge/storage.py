"""Durable files: atomic writes that never leave a half-written file or a stray temporary, disk-full
as a typed :class:`StorageFullError`, and a free-space check against a session's estimated size.

``atomic_write`` writes ``<name>.tmp`` beside the target, flushes and fsyncs it, optionally keeps the
file it replaces as ``keep_previous`` (a hard link, so the target name never disappears), renames
the temporary over the target and fsyncs the folder. On any failure the temporary is removed and the
target (and ``keep_previous``) are left as they were.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

from nbs_edge.errors import StorageFullError

if TYPE_CHECKING:
    from nbs_edge.config import NbsConfig

log = logging.getLogger(__name__)

_FULL = {errno.ENOSPC, errno.EDQUOT}
TEMP_SUFFIX = ".tmp"


class _CountingFile:
    """The temporary file as handed to a writer: counts the bytes offered and remembers an OSError."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self.offered = 0
        self.error: OSError | None = None

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self.offered += len(data)
        try:
            return self._f.write(data)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def flush(self) -> None:
        try:
            self._f.flush()
        except OSError as exc:
            self.error = self.error or exc
            raise


def _full_error(exc: BaseException, seen: OSError | None) -> OSError | None:
    """The ENOSPC/EDQUOT OSError behind ``exc`` (its cause/context chain, or the one the file saw)."""
    e: BaseException | None = exc
    for _ in range(16):
        if e is None:
            break
        if isinstance(e, OSError) and e.errno in _FULL:
            return e
        e = e.__cause__ or e.__context__
    return seen if seen is not None and seen.errno in _FULL else None


def as_storage_full(exc: BaseException, path: str | Path, needed_bytes: int, what: str = "") -> StorageFullError | None:
    """``exc`` as a :class:`StorageFullError` for ``path`` when a full disk is behind it, else None."""
    if isinstance(exc, StorageFullError):
        return exc
    if _full_error(exc, None) is None:
        return None
    return StorageFullError(str(path), needed_bytes, free_bytes(Path(path).parent), what)


def free_bytes(path: str | Path) -> int:
    """Bytes available to us on the file system holding ``path`` (or its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def fsync_dir(folder: str | Path) -> None:
    """Make a rename in ``folder`` durable (no-op where folders cannot be fsynced)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _keep(path: Path, previous: Path) -> None:
    """``previous`` := the current ``path`` (hard link; a copy where links are not supported)."""
    link = previous.with_name(previous.name + TEMP_SUFFIX)
    with contextlib.suppress(FileNotFoundError):
        link.unlink()
    try:
        os.link(path, link)
    except OSError as exc:
        if exc.errno in _FULL:
            raise
        shutil.copy2(path, link)
    os.replace(link, previous)


def atomic_write(path: str | Path, content: bytes | Callable[[IO[bytes]], object], *,
                 keep_previous: str | Path | None = None, size_hint: int = 0, what: str = "") -> Path:
    """Write ``content`` (bytes, or a function writing to a binary file) to ``path`` atomically.

    ``keep_previous``: where the file being replaced is kept (e.g. ``prev.pt``), also atomically.
    ``size_hint``: the expected size, reported as the bytes needed when the disk is full.
    Raises StorageFullError on ENOSPC/EDQUOT (nothing left behind); other errors propagate unchanged.
    """
    path = Path(path)
    tmp = path.with_name(path.name + TEMP_SUFFIX)
    counting: _CountingFile | None = None
    try:
        with open(tmp, "wb") as f:
            counting = _CountingFile(f)
            if isinstance(content, bytes | bytearray | memoryview):
                counting.write(content)
            else:
                content(counting)  # type: ignore[arg-type]
            counting.flush()
            os.fsync(f.fileno())
        if keep_previous is not None and path.exists():
            _keep(path, Path(keep_previous))
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        full = _full_error(exc, counting.error if counting else None)
        if full is not None:
            offered = counting.offered if counting else 0
            raise StorageFullError(str(path), max(size_hint, offered), free_bytes(path.parent),
                                   what or type(exc).__name__) from exc
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str, **kw) -> Path:
    """:func:`atomic_write` of UTF-8 text."""
    data = text.encode("utf-8")
    return atomic_write(path, data, size_hint=len(data), **kw)


# --------------------------------------------------------------------------- session size


@dataclass(frozen=True)
class SessionSizeEstimate:
    """Upper-bound disk use of one session (bytes); see :func:`estimate_session_bytes`."""

    views: int
    recording_bytes: int  # the session MCAP
    checkpoint_bytes: int  # one trainer checkpoint at the Gaussian cap
    checkpoint_files: int  # last + previous + the temporary while one is written
    report_bytes: int  # plots, JSON reports, state

    @property
    def total_bytes(self) -> int:
        return self.recording_bytes + self.checkpoint_files * self.checkpoint_bytes + self.report_bytes


_VIEW_EXTRA_BYTES = 64 * 1024  # arm state, /tf, calibration, /views, /selection, /metrics, events per view
_REPORT_BYTES = 8 << 20
_FLOATS_PER_GAUSSIAN_FIXED = 3 + 3 + 4 + 1 + 3 + 1  # means, scales, quats, opacity, sh0, one extra channel
_STRATEGY_FLOATS_PER_GAUSSIAN = 4  # densification statistics
_VIEW_FLOATS_PER_PIXEL = 3 + 1 + 1 + 3 + 1 + 1  # image, depth, mono depth, normals, object and valid masks


def estimate_session_bytes(cfg: NbsConfig) -> SessionSizeEstimate:
    """Disk a session of ``cfg`` may use, from the image size, the view counts and the recording settings.

    Per view the recording holds the colour image (PNG: raw size; JPEG: a quarter of it), the depth
    (2 or 4 B/px), the aligned depths and object mask (9 B/px) and, with a tactile sensor, one gel
    image; checkpoints hold the model at ``train.densify.max_gaussians`` with its two Adam moments
    and every view as float32 maps. Compression only makes the real figures smaller.
    """
    w, h = cfg.camera.width, cfg.camera.height
    px = w * h
    views = cfg.supervisor.initial_views + cfg.supervisor.views_to_add
    rec = cfg.recording
    color = px * 3 if rec.color_format == "png" else px * 3 // 4
    depth = px * (2 if rec.depth_encoding == "16UC1" else 4)
    priors = px * (4 + 4 + 1)
    tactile = 0 if cfg.tactile.type == "none" else cfg.sim.tactile.image_size_px ** 2 * 3
    per_view = color + depth + priors + tactile + _VIEW_EXTRA_BYTES
    recording = views * per_view * 101 // 100 + (1 << 20)  # chunk framing, indexes, summary
    sh_rest = ((cfg.splat.sh_degree + 1) ** 2 - 1) * 3
    per_gaussian = (3 * (_FLOATS_PER_GAUSSIAN_FIXED + sh_rest) + _STRATEGY_FLOATS_PER_GAUSSIAN) * 4
    checkpoint = cfg.train.densify.max_gaussians * per_gaussian + views * px * _VIEW_FLOATS_PER_PIXEL * 4 + (1 << 20)
    return SessionSizeEstimate(views, recording, checkpoint, 3, _REPORT_BYTES)


@dataclass(frozen=True)
class SpaceCheck:
    path: str
    free_bytes: int
    needed_bytes: int
    margin_bytes: int

    @property
    def ok(self) -> bool:
        return self.free_bytes >= self.needed_bytes + self.margin_bytes


def check_free_space(path: str | Path, needed_bytes: int, margin_bytes: int = 256 << 20, *,
                     refuse: bool = True) -> SpaceCheck:
    """Compare the free space at ``path`` with ``needed_bytes`` + ``margin_bytes``.

    Below it: StorageFullError when ``refuse``, else a warning in the log. Returns the figures.
    """
    check = SpaceCheck(str(path), free_bytes(path), int(needed_bytes), int(margin_bytes))
    if not check.ok:
        what = f"a session needs about {check.needed_bytes} bytes plus a margin of {check.margin_bytes}"
        if refuse:
            raise StorageFullError(check.path, check.needed_bytes + check.margin_bytes, check.free_bytes, what)
        log.warning("%s: only %d bytes free; %s", check.path, check.free_bytes, what)
    return check
