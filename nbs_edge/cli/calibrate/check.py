"""`nbs-edge calibrate check`: reproject the board with the current calibration; non-zero above a threshold."""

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
    load_calibrate_config,
    open_rig,
    print_tables,
    skipped_table,
)
from nbs_edge.config import NbsConfig
from nbs_edge.errors import ConfigError, NbsEdgeError


@app.command("check")
def check_cmd(
    board: Path | None = typer.Option(None, "--board", help="board.toml (default with --mock: sim.board)"),
    source: Path | None = typer.Option(None, "--from", help="image folder or session MCAP instead of the camera"),
    intrinsics: Path | None = typer.Option(None, "--intrinsics", help="intrinsics JSON to check (default: the "
                                           "camera's current calibration, or the recording's)"),
    views: int = typer.Option(5, "--views", min=1, help="live: views to take"),
    threshold: float = typer.Option(1.0, "--threshold", help="fail when a view's RMS is above this (px)"),
    seed: int = typer.Option(1, "--seed", help="pose-set seed"),
    config: Path | None = CONFIG_OPT, mock: bool = MOCK_OPT, as_json: bool = JSON_OPT,
) -> None:
    """Reproject the board with the current calibration; print the error per view; exit 1 above --threshold."""
    from nbs_edge.calibration import files
    from nbs_edge.calibration.detect import detect_views
    from nbs_edge.calibration.pnp import check_views

    console = err_console if as_json else Console()  # --json: stdout holds the JSON alone
    try:
        cfg = load_calibrate_config(config, mock)
        spec = board_spec(board, cfg, mock)
        fixed = files.load_intrinsics(intrinsics).camera if intrinsics is not None else None
        images, failed, current = _check_views(cfg, spec, source, views, seed)
        camera = fixed or current
        if camera is None:
            raise ConfigError("--from an image folder needs --intrinsics (the calibration to check)")
        det = detect_views(images, spec)
        det.skipped = [*failed, *det.skipped]
        det.require(1, "check")
        res = check_views(det.views, det.skipped, spec, camera, threshold)
    except NbsEdgeError as exc:
        raise exit_error(exc) from None
    t = Table(title=f"reprojection with the current calibration (threshold {threshold} px)")
    t.add_column("view")
    t.add_column("RMS px", justify="right")
    t.add_column("")
    for name, e in res.per_view_px.items():
        t.add_row(name, f"{e:.3f}", "[red]over[/red]" if e > threshold else "ok")
    print_tables(console, t, skipped_table(res.skipped, "skipped views"))
    console.print(("[green]pass[/green]" if res.passed else "[red]FAIL[/red]") + f": worst {res.worst_px:.3f} px")
    emit_json(res.summary(), as_json)
    if not res.passed:
        raise typer.Exit(1)


def _check_views(cfg: NbsConfig, spec: Any, source: Path | None, n: int, seed: int
                 ) -> tuple[list[tuple[str, np.ndarray]], list[Any], Any]:
    if source is not None:
        from nbs_edge.calibration import sources

        imgs = sources.load_images(source, cfg.camera.id)
        return imgs.images, imgs.unreadable, imgs.intrinsics

    async def live() -> tuple[list[tuple[str, np.ndarray]], list[Any], Any]:
        from nbs_edge.calibration.poses import PoseSetOptions
        rig = open_rig(cfg)
        async with rig:
            caps, failed = await collect_pose_views(rig, cfg, spec, PoseSetOptions.hand_eye(n, seed), "check")
            return [(c.name, c.frame.color) for c in caps], failed, rig.camera.intrinsics

    return asyncio.run(live())


__all__ = ["app"]
