"""`nbs-edge calibrate tactile`: the DenseTact gel circle, crop, mask, reference image and fisheye."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console

from nbs_edge.cli.calibrate.common import (
    CONFIG_OPT,
    JSON_OPT,
    MOCK_OPT,
    app,
    emit_json,
    err_console,
    exit_error,
    json_bytes,
    load_calibrate_config,
    open_rig,
    result_settings,
    twin_truth,
    write_outputs,
)
from nbs_edge.config import NbsConfig
from nbs_edge.errors import ConfigError, DataError, NbsEdgeError


@app.command("tactile")
def tactile_cmd(
    source: Path | None = typer.Option(None, "--from", help="folder of raw no-contact images, or a session MCAP"),
    out: Path | None = typer.Option(None, "--out", "-o", help="DenseTact JSON (default tactile.calibration_file "
                                    "or densetact.json)"),
    frames: int = typer.Option(10, "--frames", min=1, help="live: no-contact frames to average"),
    fisheye_from: Path | None = typer.Option(None, "--fisheye-from", help="fisheye board views (folder)"),
    board: Path | None = typer.Option(None, "--board", help="board.toml of the --fisheye-from views"),
    gel_edge_deg: float = typer.Option(90.0, "--gel-edge-deg", help="datasheet: gel rim angle off the axis"),
    crop_size: int | None = typer.Option(None, "--crop-size", help="square crop side (default 640 when it fits)"),
    exposure: float = typer.Option(156.0, "--exposure", help="V4L2 exposure_time_absolute to record"),
    calibration_id: str | None = typer.Option(None, "--id", help="calibration id (default <sensor>-<date>)"),
    max_rms: float = typer.Option(1.0, "--max-rms", help="fisheye solve: refuse above this RMS (px)"),
    force: bool = typer.Option(False, "--force", help="write even above --max-rms"),
    config: Path | None = CONFIG_OPT, mock: bool = MOCK_OPT, as_json: bool = JSON_OPT,
) -> None:
    """DenseTact gel circle (cv2.HoughCircles), crop, mask and reference image; fisheye model from a board set
    (cv2.fisheye.calibrate) or the datasheet; writes the per-sensor file drivers/densetact.py reads."""
    import cv2

    from nbs_edge.calibration import files, tactile

    console = err_console if as_json else Console()  # --json: stdout holds the JSON alone
    try:
        cfg = load_calibrate_config(config, mock, tactile=True)
        images, offset, full_size, truth, old_radius = _tactile_frames(cfg, source, frames)
        circle = tactile.find_gel_circle(images)
        if old_radius is not None and circle.radius >= old_radius - 1.0:
            raise DataError(f"the gel circle found (radius {circle.radius:.1f} px) is the current calibration's "
                            f"mask (radius {old_radius:.1f} px), not the gel's rim; calibrate from raw frames "
                            "with --from")
        full = tactile.GelCircle((circle.center[0] + offset[0], circle.center[1] + offset[1]), circle.radius,
                                 circle.reference, circle.frames, circle.hough_center, circle.hough_radius)
        crop = tactile.choose_crop(full, full_size, crop_size)
        rms = None
        if fisheye_from is not None:
            fisheye, rms = _fisheye_from_board(fisheye_from, board, full_size)
            source_fe = "board"
        else:
            fisheye = tactile.datasheet_fisheye(full, full_size, gel_edge_deg)
            source_fe = f"datasheet (equidistant, rim at {gel_edge_deg:g} deg)"
    except NbsEdgeError as exc:
        raise exit_error(exc) from None
    out_path = out or Path(cfg.tactile.calibration_file or "densetact.json")
    ref_path = out_path.with_name(out_path.stem + "_reference.png")
    cal_id = calibration_id or f"{cfg.tactile.id}-{files.provenance()['created_utc'][:10]}"
    console.print(f"gel circle: centre ({full.center[0]:.2f}, {full.center[1]:.2f}) px, radius {full.radius:.2f} px "
                  f"(Hough: {full.hough_center[0] + offset[0]:.1f}, {full.hough_center[1] + offset[1]:.1f}, "
                  f"{full.hough_radius:.1f}); crop {crop}; fisheye from {source_fe}"
                  + (f", RMS {rms:.3f} px" if rms is not None else ""))
    accepted = rms is None or rms <= max_rms
    if accepted or force:
        data = files.densetact_dict(cal_id, full_size, full.center, full.radius, crop, exposure, fisheye,
                                    ref_path.name, {"fisheye_source": source_fe, "frames": full.frames,
                                                    "settings": result_settings(config, mock, source,
                                                                          gel_edge_deg=gel_edge_deg)})
        ref = tactile.crop_reference(full, crop)
        ok, png = cv2.imencode(".png", cv2.cvtColor(ref, cv2.COLOR_RGB2BGR))
        try:
            write_outputs([(ref_path, png.tobytes()), (out_path, json_bytes(data))])
        except NbsEdgeError as exc:
            raise exit_error(exc) from None
        console.print(f"wrote {out_path} and {ref_path}")
    else:
        console.print(f"[red]fisheye RMS {rms:.3f} px is over --max-rms {max_rms}: nothing written[/red]")
    summary: dict[str, Any] = {"center_px": list(full.center), "radius_px": full.radius, "crop_size": crop,
                               "written": bool(accepted or force), "file": str(out_path)}
    if truth is not None:
        summary["truth"] = {"center_px": truth["tactile"]["center_px"], "radius_px": truth["tactile"]["radius_px"]}
    emit_json(summary, as_json)
    if not (accepted or force):
        raise typer.Exit(1)


def _tactile_frames(cfg: NbsConfig, source: Path | None, n: int
                    ) -> tuple[list[np.ndarray], tuple[float, float], tuple[int, int], dict[str, Any] | None,
                               float | None]:
    """(frames, crop offset in the full image, full image size, truth, radius of the mask already applied)."""
    if source is not None:
        from nbs_edge.calibration import sources

        imgs = sources.tactile_images(source, cfg.tactile.id)
        if not imgs.images:
            raise DataError(f"--from {source}: no readable images")
        h, w = imgs.images[0][1].shape[:2]
        return [im for _, im in imgs.images], (0.0, 0.0), (w, h), None, None

    async def live() -> tuple[list[np.ndarray], tuple[float, float], tuple[int, int], dict[str, Any] | None,
                              float | None]:
        from nbs_edge.calibration.session import tactile_frames

        rig = open_rig(cfg, tactile=True)
        async with rig:
            got = await tactile_frames(rig.tactile, n)
            truth = twin_truth(rig)
        old = getattr(rig.tactile, "calibration", None)  # a DenseTact delivers crops of its current calibration
        if old is not None and hasattr(old, "crop_origin"):
            x0, y0 = old.crop_origin
            return [f.image for f in got], (float(x0), float(y0)), (old.image_width, old.image_height), truth, \
                float(old.radius)
        h, w = got[0].image.shape[:2]
        return [f.image for f in got], (0.0, 0.0), (w, h), truth, None

    return asyncio.run(live())


def _fisheye_from_board(folder: Path, board: Path | None, size: tuple[int, int]) -> tuple[Any, float]:
    from nbs_edge.calibration import sources
    from nbs_edge.calibration.board import BoardSpec
    from nbs_edge.calibration.detect import detect_views
    from nbs_edge.calibration.intrinsics import solve_intrinsics

    if board is None:
        raise ConfigError("--fisheye-from needs --board (the board.toml of those views)")
    spec = BoardSpec.load(board)
    imgs = sources.image_folder(folder)
    det = detect_views(imgs.images, spec)
    det.skipped = [*imgs.unreadable, *det.skipped]
    res = solve_intrinsics(det, spec, "fisheye")
    if (res.camera.width, res.camera.height) != size:
        raise DataError(f"--fisheye-from {folder}: views are {res.camera.width}x{res.camera.height}, the tactile "
                        f"images {size[0]}x{size[1]}")
    return res.camera, res.rms_px
