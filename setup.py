"""Package layout (hal/, drivers/, sims/ install as nbs_edge.hal, .drivers, .sims; examples/ and systemd/ as the
package data nbs_edge.examples and nbs_edge.systemd) and the compiled CPU kernel."""

import sys
from pathlib import Path

from setuptools import find_packages, setup

sys.path.insert(0, str(Path(__file__).resolve().parent))

from build_ext_config import extension_modules  # noqa: E402

ROOTS = {"nbs_edge": "nbs_edge", "nbs_edge.hal": "hal", "nbs_edge.drivers": "drivers", "nbs_edge.sims": "sims",
         "nbs_edge.examples": "examples", "nbs_edge.systemd": "systemd"}


def _packages() -> list[str]:
    found: list[str] = []
    for name, folder in ROOTS.items():
        found.append(name)
        found += [f"{name}.{sub}" for sub in find_packages(folder)]
    return sorted(set(found))


setup(packages=_packages(), package_dir=ROOTS, ext_modules=extension_modules())
