"""The sdist builds, holds what the build needs (build_ext_config.py, the C sources and headers, the
package data), and installs into a clean venv where the CLI, the kernel and the shipped files work."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytest.importorskip("build")


def _run(cmd: list[str], cwd: Path, timeout: int = 900) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


@pytest.mark.slow
def test_the_sdist_installs_in_a_clean_venv(tmp_path):
    _run([sys.executable, "-m", "build", "--sdist", "--no-isolation", "--outdir", str(tmp_path / "dist")], ROOT)
    (sdist,) = (tmp_path / "dist").glob("nbs_edge-*.tar.gz")
    with tarfile.open(sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    for name in ("build_ext_config.py", "setup.py", "pyproject.toml", "nbs_edge/splat/csrc/raster.c",
                 "nbs_edge/splat/csrc/nbs_common.h", "nbs_edge/splat/csrc/tile.h",
                 "nbs_edge/splat/csrc/composite_blocks.c", "nbs_edge/planning/gen3.urdf",
                 "examples/demo.toml", "examples/foxglove-layout.json", "systemd/nbs-edge.service",
                 "systemd/udev/80-nbs-edge-oakd.rules", "docs/hardware.md"):
        assert name in names, name
    venv = tmp_path / "clean"
    _run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", str(venv)], tmp_path)
    py = venv / "bin" / "python"
    # nbs-edge itself from the sdist (its build in an isolated env, as pip does it); its dependencies
    # (torch and the rest) are not downloaded again: the dev venv's site-packages are on the path
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(sdist)], tmp_path)
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path).strip())
    (site / "dev-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    assert _run([str(venv / "bin" / "nbs-edge"), "--version"], tmp_path).startswith("nbs-edge ")
    probe = ("import nbs_edge, nbs_edge.splat.kernel as k; from nbs_edge.planning.kinematics import Gen3Kinematics; "
             "Gen3Kinematics(); print(nbs_edge.__file__); print(k.available())")
    where, kernel = _run([str(py), "-c", probe], tmp_path).split()
    assert where.startswith(str(venv)), where  # the installed copy, not the checkout
    assert kernel == "True"  # the C kernel was built from the sdist's sources
    out = _run([str(venv / "bin" / "nbs-edge"), "examples", str(tmp_path / "ex")], tmp_path)
    assert (tmp_path / "ex" / "examples" / "foxglove-layout.json").is_file() and "wrote" in out
