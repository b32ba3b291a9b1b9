"""Registry lookups and the config/devices CLI commands."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from nbs_edge import registry
from nbs_edge.cli.app import app
from nbs_edge.errors import ConfigError, MissingExtraError

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def test_unknown_backend_lists_known():
    with pytest.raises(ConfigError, match="camera.type: unknown backend 'kinect'; known: .*oakd"):
        registry.find_backend("camera", "kinect")


def test_missing_sdk_names_the_extra(monkeypatch):
    fake = registry.Backend("camera", "fake", "nbs_edge_fake_vendor_module:Cam", "test", "nbs_edge_fake_vendor_module",
                            "fakeextra", True)
    with pytest.raises(MissingExtraError, match=r"pip install 'nbs-edge\[fakeextra\]'"):
        registry.load_class(fake)
    res = registry.probe(fake)
    assert not res.usable and "fakeextra" in res.reason


def test_config_show_prints_effective_toml(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[camera]\nwidth = 320\n")
    res = runner.invoke(app, ["config", "show", "--config", str(f)])
    assert res.exit_code == 0, res.output
    assert "width = 320" in res.output and "[fisher]" in res.output


def test_config_check_ok_and_error(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text("[train]\nsteps = 10\n")
    res = runner.invoke(app, ["config", "check", str(good)])
    assert res.exit_code == 0 and "ok" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\ntyp = 'sim'\n")
    res = runner.invoke(app, ["config", "check", str(bad)])
    assert res.exit_code == 2
    assert "camera.typ: unknown key; did you mean 'type'?" in res.output


def test_devices_lists_every_backend():
    res = runner.invoke(app, ["devices"])
    assert res.exit_code == 0, res.output
    for b in registry.backends():
        assert b.type in res.output
