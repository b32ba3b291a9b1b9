"""`nbs-edge calibrate board`: a printable ChArUco board (PNG, PDF) and its spec (TOML)."""

from __future__ import annotations

from pathlib import Path

import typer

from nbs_edge.cli.calibrate.common import JSON_OPT, app, emit_json, err_console, exit_error
from nbs_edge.errors import NbsEdgeError


@app.command("board")
def board_cmd(
    out: Path = typer.Option(..., "--out", "-o", help="folder for board.png, board.pdf, board.toml"),
    squares_x: int = typer.Option(7, "--squares-x", help="squares along x"),
    squares_y: int = typer.Option(5, "--squares-y", help="squares along y"),
    square_mm: float = typer.Option(40.0, "--square-mm", help="square side (mm)"),
    marker_mm: float = typer.Option(30.0, "--marker-mm", help="marker side (mm)"),
    dictionary: str = typer.Option("DICT_5X5_100", "--dictionary", help="OpenCV ArUco dictionary"),
    dpi: int = typer.Option(300, "--dpi", help="PNG resolution"),
    as_json: bool = JSON_OPT,
) -> None:
    """Write a printable ChArUco board (PNG, true-scale PDF) and its spec (board.toml)."""
    from nbs_edge.calibration.board import BoardSpec, write_board_files

    try:
        spec = BoardSpec(squares_x, squares_y, square_mm / 1000.0, marker_mm / 1000.0, dictionary, "options")
        paths = write_board_files(spec, out, dpi=dpi)
    except NbsEdgeError as exc:
        raise exit_error(exc) from None
    w, h = spec.size_m
    err_console.print(f"board {squares_x}x{squares_y} ({w * 1000:g} x {h * 1000:g} mm), {dictionary}: "
                      + ", ".join(str(p) for p in paths.values()))
    emit_json({k: str(v) for k, v in paths.items()} | {"board": spec.to_dict()}, as_json)
