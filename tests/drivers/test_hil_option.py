"""The root --hil option: hardware tests are skipped with the reason, run when their target is given."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT_CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"

PROBE_TEST = '''
import pytest

@pytest.mark.hil("oakd")
def test_needs_oakd(hil_target):
    assert hil_target == "18443010D1"

@pytest.mark.hil("kinova")
def test_needs_kinova(hil_targets):
    assert hil_targets["kinova"] == "192.168.1.10"

def test_plain():
    pass
'''


def _pytest(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "-o",
                           "markers=hil: hardware", *args, str(tmp_path)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)


def test_skipped_with_reason_then_run_when_given(tmp_path):
    shutil.copy(ROOT_CONFTEST, tmp_path / "conftest.py")
    (tmp_path / "test_probe.py").write_text(PROBE_TEST)
    out = _pytest(tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed, 2 skipped" in out.stdout
    assert "needs a real oakd; run with --hil=oakd:SERIAL" in out.stdout
    assert "run with --hil=kinova:HOST" in out.stdout
    out = _pytest(tmp_path, "--hil=oakd:18443010D1", "--hil=kinova:192.168.1.10")
    assert "3 passed" in out.stdout, out.stdout + out.stderr
    bad = _pytest(tmp_path, "--hil=oakd")
    assert bad.returncode != 0 and "expected KIND:TARGET" in bad.stderr
    unknown = _pytest(tmp_path, "--hil=lidar:1")
    assert unknown.returncode != 0 and "unknown kind 'lidar'" in unknown.stderr
