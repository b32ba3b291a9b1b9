"""Checkpoint files: atomic write, typed errors for foreign, corrupt and incompatible files."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.splat.checkpoint import FORMAT, REQUIRED, VERSION, read_checkpoint, write_checkpoint


def _state():
    s = {k: 0 for k in REQUIRED}
    s["model"] = {"w": torch.arange(5.0)}
    return s


def test_round_trip(tmp_path):
    path = write_checkpoint(_state(), tmp_path / "sub" / "c.pt")
    assert not (tmp_path / "sub" / "c.pt.tmp").exists()
    back = read_checkpoint(path)
    assert back["format"] == FORMAT and back["version"] == VERSION
    assert torch.equal(back["model"]["w"], torch.arange(5.0))


def test_incompatible_version(tmp_path):
    path = tmp_path / "c.pt"
    torch.save({"format": FORMAT, "version": VERSION + 1, **_state()}, path)
    with pytest.raises(DataError, match="version"):
        read_checkpoint(path)


@pytest.mark.parametrize("payload", [{"format": "other", "version": VERSION}, [1, 2, 3]])
def test_foreign_files(tmp_path, payload):
    path = tmp_path / "c.pt"
    torch.save(payload, path)
    with pytest.raises(DataError, match="not an nbs-edge"):
        read_checkpoint(path)


def test_corrupt_missing_and_incomplete(tmp_path):
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage")
    with pytest.raises(DataError, match="cannot read"):
        read_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(DataError, match="not found"):
        read_checkpoint(tmp_path / "none.pt")
    state = _state()
    del state["rng"]
    torch.save({"format": FORMAT, "version": VERSION, **state}, tmp_path / "inc.pt")
    with pytest.raises(DataError, match="rng"):
        read_checkpoint(tmp_path / "inc.pt")
