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
    assert svc["Restart"] == "always"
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
