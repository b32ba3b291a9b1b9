"""Shared helpers for the driver tests (imported as a plain module: tests/drivers is on sys.path)."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

import cv2
import numpy as np


def run(coro: Coroutine[Any, Any, Any], timeout: float = 30.0) -> Any:
    """Run a scenario on a fresh loop with an overall deadline (a hang is a failure)."""
    return asyncio.run(asyncio.wait_for(coro, timeout))


async def wait_until(pred: Callable[[], bool], timeout: float, what: str) -> None:
    """Poll ``pred`` without blocking the loop; AssertionError naming ``what`` on timeout."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.01)


# --------------------------------------------------------------------------- DenseTact stand-ins

DT_CENTER = (520.0, 380.0)  # crop origin (200, 60) for a 640 crop
DT_RADIUS = 300.0


def densetact_calibration_dict(**over: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"calibration_id": "dt-test-0001", "image_size": [1024, 768], "center": list(DT_CENTER),
                         "radius": DT_RADIUS, "crop_size": 640, "exposure": 156,
                         "fisheye": {"fx": 380.0, "fy": 381.0, "cx": 521.5, "cy": 379.5, "k": [0.01, -0.002, 0.0, 0.0]}}
    d.update(over)
    return d


def write_json(path: Path, data: Any) -> Path:
    path.write_text(json.dumps(data))
    return path


def gel_frame(i: int, width: int = 1024, height: int = 768) -> np.ndarray:
    """A synthetic BGR frame: flat colour blocks (JPEG-friendly), frame index in the blue level."""
    img = np.zeros((height, width, 3), np.uint8)
    img[:, : width // 2] = (10 + 8 * (i % 20), 120, 200)
    img[:, width // 2:] = (10 + 8 * (i % 20), 60, 30)
    img[: height // 2, :, 1] += 40
    return img


def write_mjpg_avi(path: Path, n: int, size: tuple[int, int] = (1024, 768), fps: float = 30.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened(), "OpenCV cannot write MJPG AVI here"
    for i in range(n):
        writer.write(gel_frame(i, *size))
    writer.release()
    return path


# --------------------------------------------------------------------------- OAK-D calibration JSON

def oakd_calibration_json(color_size: tuple[int, int] = (1920, 1080)) -> dict[str, Any]:
    """A depthai eeprom JSON (schema of CalibrationHandler.eepromToJson) written by hand.

    Colour CAM_A: fx = fy = 1500, principal point (962, 538) at 1920x1080, no distortion.
    Mono CAM_B/CAM_C at 1280x800; CAM_B -> CAM_C 7.5 cm, CAM_C -> CAM_A 3.75 cm (centimetres!).
    """
    w, h = color_size

    def extr(to: int, tx: float) -> dict[str, Any]:
        return {"lengthUnit": 1, "rotationMatrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                "specTranslation": {"x": tx, "y": 0.0, "z": 0.0}, "toCameraSocket": to, "toDeviceId": "",
                "translation": {"x": tx, "y": 0.0, "z": 0.0}}

    no_extr = {"lengthUnit": 1, "rotationMatrix": [], "specTranslation": {"x": 0.0, "y": 0.0, "z": 0.0},
               "toCameraSocket": -1, "toDeviceId": "", "translation": {"x": 0.0, "y": 0.0, "z": 0.0}}

    def cam(K: list[list[float]], cw: int, ch: int, ex: dict[str, Any]) -> dict[str, Any]:
        return {"cameraType": 0, "distortionCoeff": [], "extrinsics": ex, "height": ch, "intrinsicMatrix": K,
                "lensPosition": 0, "specHfovDeg": 0.0, "width": cw}

    mono_K = [[800.0, 0.0, 640.0], [0.0, 800.0, 400.0], [0.0, 0.0, 1.0]]
    return {
        "batchName": "", "batchTime": 0, "boardConf": "", "boardCustom": "", "boardName": "OAK-D-TEST",
        "boardOptions": 0, "boardRev": "", "deviceName": "", "hardwareConf": "", "productName": "OAK-D",
        "cameraData": [
            [0, cam([[1500.0, 0.0, 962.0], [0.0, 1500.0, 538.0], [0.0, 0.0, 1.0]], w, h, no_extr)],
            [1, cam(mono_K, 1280, 800, extr(2, -7.5))],
            [2, cam(mono_K, 1280, 800, extr(0, 3.75))],
        ],
        "housingExtrinsics": no_extr, "imuExtrinsics": no_extr, "miscellaneousData": [],
        "stereoEnableDistortionCorrection": False,
        "stereoRectificationData": {"leftCameraSocket": 1, "rightCameraSocket": 2,
                                    "rectifiedRotationLeft": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                                    "rectifiedRotationRight": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]},
        "stereoUseSpecTranslation": True, "version": 7, "verticalCameraSocket": -1,
    }
