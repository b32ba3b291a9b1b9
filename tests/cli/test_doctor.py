"""`nbs-edge doctor`: each check finds what is wrong and says what to fix. The network check is pointed
only at 127.0.0.1 (the Kortex twin, or a closed port) and makes exactly one connection."""

from __future__ import annotations

import json
import socket
import threading

from typer.testing import CliRunner

from nbs_edge.cli.app import app
from nbs_edge.cli.doctor_checks import (
    check_arm_network,
    check_calibration,
    check_extras,
    check_udev,
    run_checks,
)
from nbs_edge.config import load_config
from nbs_edge.sims.kortex_server import KortexTwinThread

runner = CliRunner()


def _kortex(port: int) -> object:
    return load_config(None, {"arm": {"type": "kortex", "host": "127.0.0.1", "port": port}})


def test_the_arm_check_reaches_the_kortex_twin():
    twin = KortexTwinThread(port=0, insecure=True)
    server = twin.start()
    try:
        check = check_arm_network(_kortex(server.port), timeout_s=2.0)
    finally:
        twin.stop()
    assert check.status == "ok" and f"127.0.0.1:{server.port}" in check.detail


def test_the_arm_check_connects_once_to_the_configured_address_only():
    accepted = []
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(8)
        srv.settimeout(3.0)
        port = srv.getsockname()[1]

        def accept() -> None:
            try:
                while True:
                    conn, addr = srv.accept()
                    accepted.append(addr)
                    conn.close()
            except OSError:
                pass

        t = threading.Thread(target=accept, daemon=True)
        t.start()
        assert check_arm_network(_kortex(port)).status == "ok"
        t.join(4.0)
    assert len(accepted) == 1


def test_an_unreachable_arm_fails_with_what_to_do():
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    check = check_arm_network(_kortex(port), timeout_s=1.0)
    assert check.status == "fail" and f"127.0.0.1:{port}" in check.detail
    assert "subnet" in check.fix
    assert check_arm_network(load_config(None)).status == "skip"  # the sim arm has no network


def test_udev_rule_for_the_oakd(tmp_path):
    cfg = load_config(None, {"camera": {"type": "oakd"}, "priors": {"mono_depth": {"type": "fallback"},
                                                                     "masks": {"type": "fallback"}}})
    assert check_udev(cfg, (tmp_path,)).status == "fail"
    assert "80-nbs-edge-oakd.rules" in check_udev(cfg, (tmp_path,)).fix
    (tmp_path / "80-nbs-edge-oakd.rules").write_text('SUBSYSTEM=="usb", ATTRS{idVendor}=="03e7", MODE="0660"\n')
    assert check_udev(cfg, (tmp_path,)).status == "ok"
    assert check_udev(load_config(None), (tmp_path,)).status == "skip"


def test_extras_needed_by_the_config_fail_when_missing():
    cfg = load_config(None, {"live": {"enabled": True}})
    by_name = {c.name: c for c in check_extras(cfg, find=lambda m: None if m in ("foxglove", "ray") else object())}
    assert by_name["extra [live]"].status == "fail" and "nbs-edge[live]" in by_name["extra [live]"].fix
    assert by_name["extra [sweep]"].status == "skip"  # missing, but this config does not need it
    assert by_name["extra [sims]"].status == "ok"


def test_calibration_file_of_another_camera_fails(tmp_path):
    from nbs_edge.calibration.files import atomic_write_json, intrinsics_dict
    from nbs_edge.geometry import PinholeCamera

    path = tmp_path / "intrinsics.json"
    atomic_write_json(path, intrinsics_dict("AAA111", PinholeCamera(160, 120, 100.0, 100.0, 80.0, 60.0), 0.3, 12))
    cfg = load_config(None, {"camera": {"serial": "BBB222"}})
    cfg.camera.intrinsics_file = str(path)
    (check,) = [c for c in check_calibration(cfg) if c.name == "camera intrinsics"]
    assert check.status == "fail" and "AAA111" in check.detail and "BBB222" in check.detail
    cfg.camera.serial = "AAA111"
    (check,) = [c for c in check_calibration(cfg) if c.name == "camera intrinsics"]
    assert check.status == "ok"


def test_doctor_cli_json_and_exit_code(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = tmp_path / "cell.toml"
    cfg.write_text(f'[arm]\ntype = "kortex"\nhost = "127.0.0.1"\nport = {port}\n')
    res = runner.invoke(app, ["doctor", "--config", str(cfg), "--json", "--timeout", "1", "--runs-dir",
                              str(tmp_path / "runs")])
    assert res.exit_code == 1, res.output  # the arm does not answer
    checks = {c["name"]: c for c in json.loads(res.stdout)}
    assert checks["arm network"]["status"] == "fail"
    assert checks["disk space"]["status"] == "ok" and checks["CPU kernel"]["status"] in ("ok", "warn")
    names = [c.name for c in run_checks(load_config(None))]
    assert names[0] == "udev rules" and "arm network" in names and "disk space" in names
