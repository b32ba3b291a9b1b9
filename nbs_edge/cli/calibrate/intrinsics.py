"""`nbs-edge calibrate intrinsics`: camera intrinsics from ChArUco views (live, MCAP or images)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from nbs_edge.cli.calibrate.common import (
    CONFIG_OPT,
    JSON_OPT,
    MOCK_OPT,
    app,
    board_spec,
    collect_pose_views,
    emit_json,
    err_console,
    exit_error,
    json_bytes,
    load_calibrate_config,
    make_progress,
    open_rig,
    png_bytes,
    print_tables,
    result_settings,
    skipped_table,
    twin_truth,
    write_outputs,
)
from nbs_edge.config import NbsConfig
from nbs_edge.errors import ConfigError, NbsEdgeError
from nbs_edge.geometry import FisheyeCamera


def _intrinsics_views(cfg: NbsConfig, spec: Any, source: Path | None, n_views: int, handheld: bool, seed: int,
                      timeout_s: float = 300.0) -> tuple[list[tuple[str, np.ndarray]], list[Any], str | None, dict[str, Any] | None]:
    """(named images, unreadable/failed views, camera serial, truth) from the recording or the rig."""
    from nbs_edge.calibration import sources

    if source is not None:
        imgs = sources.load_images(source, cfg.camera.id)
        return imgs.images, imgs.unreadable, cfg.camera.serial, None

    async def live() -> tuple[list[tuple[str, np.ndarray]], list[Any], str | None, dict[str, Any] | None]:
        from nbs_edge.calibration.detect import BoardDetector
        from nbs_edge.calibration.poses import PoseSetOptions
        from nbs_edge.calibration.session import camera_serial, handheld_views

        rig = open_rig(cfg)
        async with rig:
            if handheld:
                with make_progress() as progress:
                    task = progress.add_task("views", total=n_views)

                    def on_view(name: str, det: Any, kept: int, coverage: float) -> None:
                        seen = f"{det.n} corners" if hasattr(det, "n") else det.reason
                        progress.update(task, completed=kept,
                                        description=f"{name}: {seen}, image covered {coverage:.0%}")

                    images = await handheld_views(rig.camera, BoardDetector(spec), n_views, timeout_s=timeout_s,
                                                  on_view=on_view)
                failed: list[Any] = []
            else:
                caps, failed = await collect_pose_views(rig, cfg, spec, PoseSetOptions.intrinsics(n_views, seed),
                                                         "intrinsics")
                images = [(c.name, c.frame.color) for c in caps]
            return images, failed, camera_serial(rig.camera, cfg.camera.serial), twin_truth(rig)

    return asyncio.run(live())


@app.command("intrinsics")
def intrinsics_cmd(
    board: Path | None = typer.Option(None, "--board", help="board.toml (default with --mock: sim.board)"),
    source: Path | None = typer.Option(None, "--from", help="image folder or session MCAP instead of the camera"),
    out: Path | None = typer.Option(None, "--out", "-o", help="intrinsics JSON (default camera.intrinsics_file "
                                    "or camera_intrinsics.json)"),
    report: Path | None = typer.Option(None, "--report", help="coverage/residual PNG (default: beside --out)"),
    model: str = typer.Option("pinhole", "--model", help="pinhole or fisheye"),
    terms: str = typer.Option("k1k2p1p2", "--terms", help="pinhole distortion: k1k2p1p2, k3 or rational"),
    views: int = typer.Option(16, "--views", min=1, help="live: views to take"),
    handheld: bool = typer.Option(False, "--handheld", help="live: the board is moved by hand (the arm stays)"),
    timeout_s: float = typer.Option(300.0, "--timeout", help="--handheld: give up after this many seconds"),
    serial: str | None = typer.Option(None, "--serial", help="camera serial for the file (default: the device's)"),
    min_views: int = typer.Option(6, "--min-views", min=3, help="fail with fewer usable views"),
    max_rms: float = typer.Option(1.0, "--max-rms", help="refuse to write above this RMS (px)"),
    seed: int = typer.Option(0, "--seed", help="pose-set seed"),
    force: bool = typer.Option(False, "--force", help="write even above --max-rms"),
    config: Path | None = CONFIG_OPT, mock: bool = MOCK_OPT, as_json: bool = JSON_OPT,
) -> None:
    """Camera intrinsics from ChArUco views (cv2.calibrateCamera / cv2.fisheye.calibrate) with outlier rejection."""
    from nbs_edge.calibration import files
    from nbs_edge.calibration import report as figures
    from nbs_edge.calibration.detect import detect_views
    from nbs_edge.calibration.intrinsics import solve_intrinsics

    console = err_console if as_json else Console()  # --json: stdout holds the JSON alone
    try:
        cfg = load_calibrate_config(config, mock)
        spec = board_spec(board, cfg, mock)
        images, failed, device_serial, truth = _intrinsics_views(cfg, spec, source, views, handheld, seed,
                                                                 timeout_s)
        serial = serial or device_serial
        if not serial:
            raise ConfigError("the intrinsics file names the camera serial: give --serial or camera.serial")
        det = detect_views(images, spec)
        det.skipped = [*failed, *det.skipped]
        res = solve_intrinsics(det, spec, model, terms, min_views)  # type: ignore[arg-type]
    except NbsEdgeError as exc:
        raise exit_error(exc) from None
    t = Table(title=f"intrinsics: {res.model} ({res.terms}), {res.views_used} views, RMS {res.rms_px:.3f} px")
    t.add_column("view")
    t.add_column("RMS px", justify="right")
    for name, e in res.per_view_px.items():
        t.add_row(name, f"{e:.3f}")
    for name, e in res.rejected.items():
        t.add_row(f"{name} (rejected)", f"{e:.3f}")
    print_tables(console, t, skipped_table(res.skipped, "skipped views"))
    c = res.camera
    coeffs = [float(v) for v in (c.k if isinstance(c, FisheyeCamera) else c.dist)]
    console.print(f"fx {c.fx:.3f}  fy {c.fy:.3f}  cx {c.cx:.3f}  cy {c.cy:.3f}  "
                  f"{'k' if model == 'fisheye' else 'dist'} {np.round(coeffs, 5).tolist()}  coverage {res.coverage():.0%}")
    summary: dict[str, Any] = res.summary()
    accepted = res.rms_px <= max_rms
    out_path = out or Path(cfg.camera.intrinsics_file or "camera_intrinsics.json")
    report_path = report or out_path.with_suffix(".png")
    if accepted or force:
        try:
            data = files.intrinsics_dict(serial, c, res.rms_px, res.views_used,
                                         {"camera_id": cfg.camera.id, "board": spec.to_dict(),
                                          "settings": result_settings(config, mock, source, model=model, terms=terms,
                                                                views=views, seed=seed, min_views=min_views,
                                                                max_rms=max_rms, handheld=handheld),
                                          "coverage": res.coverage(), "rejected": res.rejected,
                                          "skipped": {s.name: s.reason for s in res.skipped}})
            write_outputs([(report_path, png_bytes(lambda p: figures.intrinsics_figure(res, p))),
                        (out_path, json_bytes(data))])
        except NbsEdgeError as exc:
            raise exit_error(exc) from None
        console.print(f"wrote {out_path} and {report_path}")
    else:
        console.print(f"[red]RMS {res.rms_px:.3f} px is over --max-rms {max_rms}: nothing written "
                      "(--force writes it anyway)[/red]")
    summary.update(written=bool(accepted or force), file=str(out_path), dist=coeffs,
                   skipped=[s.name for s in res.skipped], rejected=list(res.rejected))
    if truth is not None:
        summary["truth"] = truth["intrinsics"]
    emit_json(summary, as_json)
    if not (accepted or force):
        raise typer.Exit(1)
