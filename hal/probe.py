"""What a backend reports about itself before it is used (``nbs-edge devices``)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ProbeResult:
    """Whether a backend can be used here (SDK importable), why not, and the devices it detects."""

    usable: bool
    reason: str = ""
    devices: list[str] = field(default_factory=list)


__all__ = ["ProbeResult"]
