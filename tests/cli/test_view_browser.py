"""`nbs-edge view` serves a page that a real headless browser (Debian's chromium, software WebGL) renders:
the splat's colour shows up on the canvas within 20 s. Skipped, with the reason, where chromium is absent
(`.ci/run` installs it when it runs as root)."""

from __future__ import annotations

import asyncio
import base64
import json
import shutil
import socket
import subprocess
import time
import urllib.request

import cv2
import numpy as np
import pytest
import torch

from nbs_edge.cli.view_cmd import serve
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.ply import save_ply
from nbs_edge.splat.views import TrainingView
from nbs_edge.supervisor.exports import write_cameras

pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DEADLINE_S = 20.0


def _magenta_run(tmp_path):
    """A run folder: a magenta splat (nothing else in the viewer is magenta) and two green views."""
    g = torch.Generator().manual_seed(0)
    n = 3000
    means = torch.randn(n, 3, generator=g) * 0.04 + torch.tensor([0.5, 0.0, 0.1])
    model = Gaussians.create(means, torch.full((n, 3), 0.006), opacities=0.9,
                             colors=torch.tensor([[1.0, 0.0, 1.0]]).expand(n, 3).clone(), sh_degree=0)
    save_ply(model, tmp_path / "model.ply")
    cam = PinholeCamera(160, 120, 120.0, 120.0, 80.0, 60.0)
    green = torch.zeros(120, 160, 3)
    green[..., 1] = 1.0
    views = [TrainingView(green, cam, look_at(eye, [0.5, 0, 0.1]), name=f"init-{i:03d}")
             for i, eye in enumerate(([0.9, 0.3, 0.4], [0.2, -0.3, 0.45]))]
    write_cameras(views, [v.T_world_camera for v in views], tmp_path)
    return tmp_path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _screenshots(devtools_ws: str, url: str, deadline_s: float):
    """Navigate to ``url`` and yield (seconds since navigation, BGR screenshot) about every second."""
    async with websockets.connect(devtools_ws, max_size=None) as ws:
        ids = iter(range(1, 10**6))

        async def call(method: str, **params):
            i = next(ids)
            await ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                m = json.loads(await ws.recv())
                if m.get("id") == i:
                    return m.get("result", {})

        await call("Page.enable")
        t0 = time.monotonic()
        await call("Page.navigate", url=url)
        while time.monotonic() - t0 < deadline_s:
            await asyncio.sleep(1.0)
            shot = await call("Page.captureScreenshot", format="png")
            img = cv2.imdecode(np.frombuffer(base64.b64decode(shot["data"]), np.uint8), cv2.IMREAD_COLOR)
            yield time.monotonic() - t0, img


def _magenta_pixels(img: np.ndarray) -> int:
    b, g, r = (img[..., k].astype(int) for k in range(3))
    return int(((r > 150) & (b > 150) & (g < 110)).sum())


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium); "
                    "the browser test needs a real headless browser")
def test_a_headless_browser_renders_the_splat_within_20_s(tmp_path):
    run = _magenta_run(tmp_path)
    viewer = serve(run, port=0)
    port = _free_port()
    proc = subprocess.Popen([CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                             "--enable-unsafe-swiftshader", "--no-first-run", "--disable-extensions",
                             f"--remote-debugging-port={port}", f"--user-data-dir={tmp_path / 'profile'}",
                             "--window-size=800,600", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        page = None
        for _ in range(150):
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=1))
                page = next(t for t in tabs if t["type"] == "page")
                break
            except (OSError, StopIteration, ValueError):
                time.sleep(0.1)
        assert page is not None, "chromium's DevTools endpoint did not come up"

        async def first_render() -> tuple[float, int, np.ndarray | None]:
            last = None
            async for t, img in _screenshots(page["webSocketDebuggerUrl"], viewer.url, DEADLINE_S):
                last = img
                if _magenta_pixels(img) > 300:
                    return t, _magenta_pixels(img), img
            return DEADLINE_S, 0 if last is None else _magenta_pixels(last), last

        seconds, pixels, img = asyncio.run(first_render())
        if img is not None:
            cv2.imwrite(str(tmp_path / "screenshot.png"), img)
        assert pixels > 300, f"no splat on the canvas after {seconds:.0f} s (see {tmp_path / 'screenshot.png'})"
        assert img.std() > 5.0  # a page with content, not a blank one
    finally:
        proc.kill()
        proc.wait(10)
        viewer.close()


def test_view_on_a_folder_without_a_model_names_what_it_looked_for(tmp_path):
    (tmp_path / "run").mkdir()
    with pytest.raises(DataError, match=r"no model to show: looked for .*run/model\.ply"):
        serve(tmp_path / "run", port=0)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DataError, match="not a .ply file"):
        serve(tmp_path / "notes.txt", port=0)
