"""Atomic writes, disk full as StorageFullError (on a real full tmpfs where the machine allows one), the
free-space check, and the session size estimate against files actually written."""

from __future__ import annotations

import errno
import io
import logging
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from nbs_edge.config import NbsConfig, RecordingConfig
from nbs_edge.errors import StorageFullError
from nbs_edge.hal.readings import Provenance, RgbdFrame, TactileFrame
from nbs_edge.recording import SessionWriter
from nbs_edge.splat.checkpoint import REQUIRED, read_checkpoint, write_checkpoint
from nbs_edge.splat.model import Gaussians
from nbs_edge.storage import atomic_write, atomic_write_text, check_free_space, estimate_session_bytes
from tests.recording.session_builder import CAMERA, TACTILE_CAM


def _files(folder) -> set[str]:
    return {p.name for p in folder.iterdir()}


def test_atomic_write_replaces_and_keeps_the_previous_file(tmp_path):
    target, prev = tmp_path / "last.pt", tmp_path / "prev.pt"
    atomic_write(target, b"first", keep_previous=prev)
    assert target.read_bytes() == b"first" and not prev.exists()
    old_inode = target.stat().st_ino
    atomic_write(target, lambda f: f.write(b"second"), keep_previous=prev)
    assert target.read_bytes() == b"second" and prev.read_bytes() == b"first"
    assert prev.stat().st_ino == old_inode  # the old file itself, not a copy that could be torn
    atomic_write_text(target, "third", keep_previous=prev)
    assert (target.read_text(), prev.read_bytes()) == ("third", b"second")
    assert _files(tmp_path) == {"last.pt", "prev.pt"}


def test_a_failed_write_leaves_every_file_as_it_was(tmp_path):
    target, prev = tmp_path / "last.pt", tmp_path / "prev.pt"
    target.write_bytes(b"good")
    prev.write_bytes(b"older")

    def broken(f):
        f.write(b"half a checkpoint")
        raise ValueError("serialiser bug")

    with pytest.raises(ValueError, match="serialiser bug"):
        atomic_write(target, broken, keep_previous=prev)
    assert (target.read_bytes(), prev.read_bytes()) == (b"good", b"older")
    assert _files(tmp_path) == {"last.pt", "prev.pt"}


class _FullAfter(io.RawIOBase):
    """A file that fails with ENOSPC once ``room`` bytes were written (what a full disk does)."""

    def __init__(self, f, room: int) -> None:
        self.f, self.room = f, room

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        if len(data) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= len(data)
        return self.f.write(data)


def test_enospc_inside_torch_save_becomes_storage_full_error(tmp_path):
    """torch wraps the OSError in 'enforce fail at inline_container.cc'; the helper finds it behind that."""
    target = tmp_path / "last.pt"
    target.write_bytes(b"good")
    state = {"w": torch.zeros(50_000)}
    with pytest.raises(StorageFullError) as info:
        atomic_write(target, lambda f: torch.save(state, _FullAfter(f, 10_000)), size_hint=200_000,
                     what="checkpoint")
    err = info.value
    assert err.path == str(target) and err.needed_bytes == 200_000 and err.errno == errno.ENOSPC
    assert str(target) in str(err) and "200000 bytes" in str(err)
    assert isinstance(err.__cause__, RuntimeError)  # the torch internal stays as the cause, not the message
    assert target.read_bytes() == b"good" and _files(tmp_path) == {"last.pt"}


def test_other_os_errors_are_not_disk_full(tmp_path):
    def denied(f):
        raise PermissionError(errno.EACCES, "denied")

    with pytest.raises(PermissionError):
        atomic_write(tmp_path / "x", denied)
    assert _files(tmp_path) == set()


_FULL_DISK_SCRIPT = textwrap.dedent("""
    import os, subprocess, sys, torch
    from pathlib import Path
    from nbs_edge.errors import StorageFullError
    from nbs_edge.splat.checkpoint import REQUIRED, read_checkpoint, write_checkpoint
    root = Path(sys.argv[1])
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(root)], check=True)
    small = {k: 0 for k in REQUIRED}
    small["model"] = {"w": torch.arange(10.0)}
    write_checkpoint(small, root / "last.pt", keep_previous=root / "prev.pt")
    write_checkpoint(small, root / "last.pt", keep_previous=root / "prev.pt")
    before = {p.name: p.read_bytes() for p in root.iterdir()}
    big = dict(small, model={"w": torch.zeros(1_000_000)})
    try:
        write_checkpoint(big, root / "last.pt", keep_previous=root / "prev.pt")
    except StorageFullError as exc:
        print("STORAGE_FULL", exc.needed_bytes, exc.free_bytes, exc)
    after = {p.name: p.read_bytes() for p in root.iterdir()}
    print("UNCHANGED", after == before, sorted(after))
    print("READABLE", float(read_checkpoint(root / "last.pt")["model"]["w"].sum()))
""")


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare (util-linux)")
def test_checkpoint_on_a_really_full_disk(tmp_path):
    """A 512 KiB tmpfs in a private mount namespace: a 4 MB checkpoint does not fit."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    probe = subprocess.run(["unshare", "-rm", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("user/mount namespaces not available here")
    res = subprocess.run(["unshare", "-rm", sys.executable, "-c", _FULL_DISK_SCRIPT, str(mnt)],
                         capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert res.returncode == 0, res.stderr
    out = dict(line.split(" ", 1) for line in res.stdout.splitlines())
    needed, free, message = out["STORAGE_FULL"].split(" ", 2)
    assert int(needed) >= 4_000_000 and int(free) < 512 * 1024 and "last.pt: disk full" in message
    assert out["UNCHANGED"] == "True ['last.pt', 'prev.pt']"  # no last.pt.tmp left on the full disk
    assert float(out["READABLE"]) == 45.0


def test_free_space_check_refuses_or_warns(tmp_path, caplog):
    free = shutil.disk_usage(tmp_path).free
    ok = check_free_space(tmp_path, 1000, margin_bytes=1000)
    assert ok.ok and ok.free_bytes > 0
    with pytest.raises(StorageFullError) as info:
        check_free_space(tmp_path / "not" / "yet", free * 2, margin_bytes=0)
    assert info.value.needed_bytes == free * 2 and info.value.free_bytes is not None
    with caplog.at_level(logging.WARNING, logger="nbs_edge.storage"):
        check = check_free_space(tmp_path, free, margin_bytes=free, refuse=False)
    assert not check.ok and "bytes free" in caplog.text


def _record_like_a_session(path, cfg: NbsConfig, views: int) -> None:
    """What a session records per view, with incompressible content: colour, depth, aligned depths, mask, gel."""
    rng = np.random.default_rng(0)
    w, h = cfg.camera.width, cfg.camera.height
    cam = type(CAMERA)(w, h, 100.0, 100.0, w / 2, h / 2, CAMERA.dist)
    side = cfg.sim.tactile.image_size_px
    gel = type(TACTILE_CAM)(side, side, 30.0, 30.0, side / 2, side / 2, TACTILE_CAM.k)
    with SessionWriter(path, cfg.recording) as writer:
        for i in range(views):
            t = 10**9 * (i + 1)
            color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            depth = rng.integers(100, 6000, (h, w)).astype(np.float32) / 1000
            writer.write_rgbd(RgbdFrame(color, depth, cam, Provenance("camera0", i, t, t), np.eye(4)), "camera0")
            for name, img in (("depth", rng.random((h, w), dtype=np.float32)),
                              ("depth_global", rng.random((h, w), dtype=np.float32)),
                              ("object_mask", rng.integers(0, 2, (h, w), dtype=np.uint8))):
                writer.write_image(f"/priors/camera0/{name}", img, t, "camera0", i)
            writer.write_tactile(TactileFrame(rng.integers(0, 256, (side, side, 3), dtype=np.uint8), "c",
                                              Provenance("tactile0", i, t + 1), gel, np.eye(4)))


def test_recording_estimate_bounds_a_recorded_session(tmp_path):
    cfg = NbsConfig(camera={"width": 320, "height": 240}, tactile={"type": "sim"},
                    supervisor={"initial_views": 4, "views_to_add": 2}, recording=RecordingConfig())
    est = estimate_session_bytes(cfg)
    assert est.views == 6
    _record_like_a_session(tmp_path / "s.mcap", cfg, 6)
    actual = (tmp_path / "s.mcap").stat().st_size
    assert actual <= est.recording_bytes <= 1.5 * actual + (2 << 20)


def _saved_model_bytes(n: int, tmp_path) -> int:
    torch.manual_seed(0)
    model = Gaussians.create(torch.randn(n, 3), torch.full((n, 3), 0.01), opacities=0.5, sh_degree=3,
                             extra_channels=1)
    opt = model.make_optimizer(NbsConfig().train.lr)
    sum(p.sum() for p in model.params.values()).backward()
    opt.step()
    state = {k: 0 for k in REQUIRED}
    state.update(model=model.state_dict(), optimizer=opt.state_dict())
    path = write_checkpoint(state, tmp_path / f"m{n}.pt")
    assert read_checkpoint(path)["model"]
    return path.stat().st_size


def test_checkpoint_estimate_per_gaussian_matches_saved_models(tmp_path):
    """The estimate's growth per Gaussian against two real saved models (params + both Adam moments)."""
    n1, n2 = 2000, 6000
    actual = (_saved_model_bytes(n2, tmp_path) - _saved_model_bytes(n1, tmp_path)) / (n2 - n1)

    def est(n: int) -> int:
        return estimate_session_bytes(NbsConfig(train={"densify": {"max_gaussians": n}})).checkpoint_bytes

    estimated = (est(n2) - est(n1)) / (n2 - n1)
    assert actual <= estimated <= 1.15 * actual
