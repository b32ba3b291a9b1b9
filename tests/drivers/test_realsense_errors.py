"""RealSense without a usable SDK: a missing package names the extra, a missing libusb says so."""

from __future__ import annotations

import builtins

import pytest

from nbs_edge import registry
from nbs_edge.config import CameraConfig, parse_config
from nbs_edge.drivers import realsense
from nbs_edge.drivers.realsense import RealSenseCamera, plan_streams, require_pyrealsense
from nbs_edge.errors import ConfigError, DeviceUnavailableError, MissingExtraError


def _block_import(monkeypatch, exc: BaseException) -> None:
    real_import = builtins.__import__

    def fake(name, *args, **kwargs):
        if name.split(".")[0] == "pyrealsense2":
            raise exc
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(__import__("sys").modules, "pyrealsense2", raising=False)
    monkeypatch.setattr(builtins, "__import__", fake)


def test_missing_libusb_is_reported_with_the_fix(monkeypatch):
    _block_import(monkeypatch, ImportError("libusb-1.0.so.0: cannot open shared object file: No such file"))
    with pytest.raises(DeviceUnavailableError, match=r"system libusb.*libusb-1\.0\.so\.0.*apt-get install libusb-1\.0-0"):
        require_pyrealsense()
    res = RealSenseCamera.probe()
    assert not res.usable and "libusb" in res.reason
    res = registry.probe(registry.find_backend("camera", "realsense"))
    assert not res.usable and "libusb" in res.reason


def test_missing_package_names_the_extra(monkeypatch):
    exc = ModuleNotFoundError("No module named 'pyrealsense2'")
    exc.name = "pyrealsense2"
    _block_import(monkeypatch, exc)
    with pytest.raises(MissingExtraError, match=r"nbs-edge\[realsense\]"):
        require_pyrealsense()
    assert "nbs-edge[realsense]" in RealSenseCamera.probe().reason


def test_connect_without_sdk_is_typed(monkeypatch):
    _block_import(monkeypatch, ImportError("libusb-1.0.so.0: cannot open shared object file"))
    cfg = parse_config({"camera": {"type": "realsense", "width": 64, "height": 48}})
    cam = registry.create("camera", cfg, {})
    assert isinstance(cam, RealSenseCamera)

    import asyncio

    async def scenario():
        with pytest.raises(DeviceUnavailableError, match="libusb"):
            await cam.connect()
        assert not cam.connected

    asyncio.run(scenario())


def test_this_machine_either_loads_it_or_explains_why():
    try:
        require_pyrealsense()
    except DeviceUnavailableError as exc:  # MissingExtraError included
        assert "realsense" in str(exc) or "libusb" in str(exc)
        assert not RealSenseCamera.probe().usable
    else:
        assert RealSenseCamera.probe().usable


def test_plan_validation():
    assert plan_streams(CameraConfig(type="realsense", fps=15)).fps == 15
    with pytest.raises(ConfigError, match="camera.fps"):
        plan_streams(CameraConfig(type="realsense", fps=12.5))
    with pytest.raises(ConfigError, match="camera.options.frame_timout_s"):
        plan_streams(CameraConfig(type="realsense", options={"frame_timout_s": 1}))
    assert realsense.LIBUSB_HINT.startswith("install the system libusb")
