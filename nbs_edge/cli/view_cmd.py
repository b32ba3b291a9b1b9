"""`nbs-edge view RUN_DIR|model.ply`: the splat in the browser (viser, the ``[live]`` extra), with the
run's camera views (``cameras.json`` and ``images/`` beside the model) as frusta with thumbnails."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import typer

from nbs_edge.errors import DataError, NbsEdgeError
from nbs_edge.recording.splat_viewer import DEFAULT_PORT, SplatViewer, ViewerCamera
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.ply import load_ply
from nbs_edge.supervisor import visuals
from nbs_edge.supervisor.exports import IMAGES_DIR, entry_pose, read_cameras


def model_file(target: Path) -> Path:
    """The PLY to show: ``target`` itself, or ``target/model.ply`` of a run folder (DataError naming what
    was looked for)."""
    if target.is_dir():
        ply = target / "model.ply"
        if not ply.is_file():
            raise DataError(f"{target}: no model to show: looked for {ply} (a run writes it when it finishes)")
        return ply
    if target.is_file():
        if target.suffix.lower() != ".ply":
            raise DataError(f"{target}: not a .ply file or a run folder")
        return target
    raise DataError(f"{target}: no such run folder or .ply file")


def cameras_beside(ply: Path) -> list[ViewerCamera]:
    """The views of ``cameras.json`` next to the PLY (none when absent), with their image when present."""
    path = ply.parent / "cameras.json"
    if not path.is_file():
        return []
    out = []
    for e in read_cameras(path):
        name = str(e["img_name"])
        img = cv2.imread(str(ply.parent / IMAGES_DIR / f"{name}.png"), cv2.IMREAD_COLOR)
        color = visuals.INITIAL_COLOR if name.startswith("init") else visuals.CHOSEN_COLOR
        out.append(ViewerCamera(name, entry_pose(e), int(e["width"]), int(e["height"]), float(e["fy"]),
                                tuple(int(255 * c) for c in color[:3]),
                                None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)))
    return out


def serve(target: Path, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> SplatViewer:
    """Start a viewer showing ``target`` (a run folder or a PLY); the caller closes it."""
    ply = model_file(target)
    model: Gaussians = load_ply(ply)
    cameras = cameras_beside(ply)
    viewer = SplatViewer(host, port, title=f"nbs-edge: {ply.parent.name if target.is_dir() else ply.name}")
    try:
        viewer.show_splat(visuals.splat_arrays(model))
        viewer.show_cameras(cameras)
    except BaseException:
        viewer.close()
        raise
    return viewer


def view(target: Path = typer.Argument(..., help="a run folder (its model.ply) or a .ply file"),
         port: int = typer.Option(DEFAULT_PORT, "--port", help="HTTP/WebSocket port"),
         host: str = typer.Option("127.0.0.1", "--host", help="address to bind (0.0.0.0: every interface)")) -> None:
    """Show a splat in the browser, with the run's camera views as frusta; Ctrl-C stops."""
    try:
        viewer = serve(target, host, port)
    except NbsEdgeError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"open {viewer.url} in a browser (Ctrl-C stops)")
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()


def register(app: typer.Typer) -> None:
    app.command("view")(view)
