"""`nbs-edge calibrate board|intrinsics|hand-eye|tactile|check`: calibration of the cell (OpenCV underneath).

Frames come from the configured devices (``--mock``: the twins on the ``calib`` scene) or from a
recording (``--from`` an MCAP or an image folder). ``--json`` prints one JSON object last; with
``--mock`` it holds the sim's truth under ``"truth"``. A result over its threshold is reported
but not written unless ``--force`` (exit 1); bad input is a clear error (exit 2) and nothing is
written. Devices are used only through the rig (``registry.build_rig``). One module per command.
"""

from nbs_edge.cli.calibrate import board, check, hand_eye, intrinsics, tactile  # noqa: F401  (register the commands)
from nbs_edge.cli.calibrate.common import app

__all__ = ["app"]
