"""One exception tree for the whole runtime.

Every error says what was wrong and where (device id, file, field). Vendor exceptions are
translated into these at the driver boundary and never escape a worker thread.
"""

from __future__ import annotations

import errno
from typing import Any


class NbsEdgeError(Exception):
    """Root of every error nbs-edge raises on purpose."""


class DeviceUnavailableError(NbsEdgeError):
    """A device (or its SDK) is not present: not found, unplugged, SDK not installed."""


class DeviceInitError(NbsEdgeError):
    """A device was found but could not be configured or started."""


class DeviceOperationError(NbsEdgeError):
    """A running device failed an operation (move refused, stream broke, fault raised)."""


class DeviceTimeoutError(DeviceOperationError, TimeoutError):
    """An operation did not complete within its budget (also a builtin TimeoutError)."""


class NotConnectedError(DeviceOperationError):
    """A device method was called before connect() or after close()."""


class StaleReadingError(DeviceOperationError):
    """`latest(max_age)` found no reading, or only one older than max_age."""


class ArmFaultError(DeviceOperationError):
    """The arm reported a fault or an emergency stop."""


class ProtocolError(NbsEdgeError):
    """Malformed bytes on a wire protocol (Kortex frames, serial lines)."""


class ConfigError(NbsEdgeError, ValueError):
    """A config file or value is invalid; the message names the dotted path."""


class DataError(NbsEdgeError, ValueError):
    """Bad data: NaN depth, wrong image shape or dtype, corrupt or incomplete recording."""


class MissingTopicsError(DataError):
    """A recording lacks topics a consumer needs."""

    def __init__(self, path: str, missing: list[str]) -> None:
        self.path = path
        self.missing = sorted(missing)
        super().__init__(f"{path}: missing required topics: {', '.join(self.missing)}")


class PoseMismatchError(DataError):
    """The camera is not where the arm and the hand-eye transform put it (or the arm is not where it was sent)."""


class StorageFullError(NbsEdgeError, OSError):
    """A write ran out of disk space (ENOSPC/EDQUOT), or a free-space check found too little.

    Names the file and the bytes it needs; ``free_bytes`` is what the file system had left (None: unknown).
    """

    def __init__(self, path: str, needed_bytes: int, free_bytes: int | None = None, what: str = "") -> None:
        self.path = str(path)
        self.needed_bytes = int(needed_bytes)
        self.free_bytes = free_bytes
        self.errno, self.filename = errno.ENOSPC, self.path  # still an ENOSPC OSError to older handlers
        free = "" if free_bytes is None else f", {free_bytes} bytes free"
        Exception.__init__(self, f"{self.path}: disk full{': ' + what if what else ''} (needs {self.needed_bytes} "
                                 f"bytes{free})")

    def __str__(self) -> str:
        return str(self.args[0])


class MissingExtraError(DeviceUnavailableError):
    """A vendor SDK is not installed; the message names the extra that provides it."""

    def __init__(self, what: str, package: str, extra: str) -> None:
        self.package = package
        self.extra = extra
        super().__init__(f"{what} needs the '{package}' package: pip install 'nbs-edge[{extra}]'")


def import_extra(module: str, what: str, package: str, extra: str) -> Any:
    """``importlib.import_module(module)``, or MissingExtraError naming the extra when its top-level
    package is not installed (an import error inside an installed package is not masked)."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] == module.split(".")[0]:
            raise MissingExtraError(what, package, extra) from None
        raise


__all__ = [
    "ArmFaultError",
    "ConfigError",
    "DataError",
    "DeviceInitError",
    "DeviceOperationError",
    "DeviceTimeoutError",
    "DeviceUnavailableError",
    "MissingExtraError",
    "import_extra",
    "MissingTopicsError",
    "NbsEdgeError",
    "NotConnectedError",
    "PoseMismatchError",
    "ProtocolError",
    "StaleReadingError",
    "StorageFullError",
]
