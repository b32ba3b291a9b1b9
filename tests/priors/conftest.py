"""Fixtures of the priors tests (helpers live in priors_fixtures.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from priors_fixtures import export_sam2


@pytest.fixture(scope="session")
def sam2_files(tmp_path_factory) -> tuple[Path, Path]:
    """The tiny SAM2-signature encoder/decoder pair, exported once."""
    return export_sam2(tmp_path_factory.mktemp("sam2"))
