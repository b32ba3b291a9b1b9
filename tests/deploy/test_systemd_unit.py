"""The systemd unit has the directives the design asks for, and every hardening line is commented."""

from __future__ import annotations

import configparser
from pathlib import Path

UNIT = Path(__file__).resolve().parents[2] / "systemd" / "nbs-edge.service"
HARDENING = ("NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp", "DevicePolicy", "ProtectKernelTunables",
             "ProtectKernelModules", "RestrictAddressFamilies", "RestrictNamespaces", "CapabilityBoundingSet",
             "SystemCallFilter")


def parse() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # keep key case
    cp.read_string(UNIT.read_text())
    return cp


def test_required_service_directives():
    svc = parse()["Service"]
    assert svc["Type"] == "notify" and int(svc["WatchdogSec"]) > 0
    assert svc["Restart"] == "on-failure"
    assert svc["RestartPreventExitStatus"] == "2"  # config errors exit 2: no restart loop
    assert "--runs-dir" in svc["ExecStart"] and "--out" not in svc["ExecStart"]
    assert int(svc["RestartSec"]) > 0
    assert int(svc["TimeoutStopSec"]) > 0
    assert svc["KillMode"] == "mixed"
    assert svc["User"] != "root"
    assert "nbs-edge run" in svc["ExecStart"]
    assert {"video", "dialout"} <= set(svc["SupplementaryGroups"].split())


def test_every_hardening_directive_has_a_comment_line_above():
    lines = UNIT.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("# --- hardening"))
    end = next(i for i, line in enumerate(lines) if line.startswith("[Install]"))
    seen = set()
    for i in range(start + 1, end):
        line = lines[i].strip()
        if line and not line.startswith("#"):
            seen.add(line.split("=", 1)[0])
            assert lines[i - 1].startswith("# "), f"{line!r} has no one-line comment above it"
    assert set(HARDENING) <= seen


def test_no_secrets_in_unit():
    text = UNIT.read_text().lower()
    assert "password=" not in text and "username=" not in text


def _verify(text: str, tmp_path) -> list[str]:
    """The lines ``systemd-analyze verify`` prints about the unit (the ExecStart binary replaced by one that exists)."""
    import shutil
    import subprocess

    import pytest

    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed here")
    unit = tmp_path / "nbs-edge.service"
    unit.write_text(text.replace("/opt/nbs-edge/.venv/bin/nbs-edge", shutil.which("true") or "/bin/true"))
    proc = subprocess.run([tool, "verify", "--man=no", str(unit)], capture_output=True, text=True, timeout=60)
    return [line for line in (proc.stdout + proc.stderr).splitlines() if str(unit) in line]


def test_systemd_analyze_verifies_the_unit(tmp_path):
    assert _verify(UNIT.read_text(), tmp_path) == []


def test_systemd_analyze_would_catch_a_bad_directive(tmp_path):
    bad = UNIT.read_text().replace("Type=notify", "Typo=notify").replace("WatchdogSec=30", "WatchdogSec=soon")
    problems = _verify(bad, tmp_path)
    assert any("Typo" in p for p in problems) and any("soon" in p or "sec value" in p for p in problems), problems
