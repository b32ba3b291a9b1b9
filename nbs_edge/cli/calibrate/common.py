"""Shared plumbing of the calibrate commands: config, board spec, rig, output, progress."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from nbs_edge import registry
from nbs_edge.config import NbsConfig, load_config
from nbs_edge.errors import ConfigError, DataError, NbsEdgeError
from nbs_edge.hal.rig import Rig

app = typer.Typer(help="Calibrate the cell: ChArUco board, camera intrinsics, hand-eye, DenseTact gel.",
                  no_args_is_help=True)
err_console = Console(stderr=True)
CONFIG_OPT = typer.Option(None, "--config", "-c", help="TOML config (defaults when absent)")
MOCK_OPT = typer.Option(False, "--mock", help="the twins on the calib scene (truth printed with --json)")
JSON_OPT = typer.Option(False, "--json", help="print one JSON object last")



def load_calibrate_config(config: Path | None, mock: bool, tactile: bool = False) -> NbsConfig:
    overrides: dict[str, Any] = {}
    if mock:
        overrides = {"camera": {"type": "sim"}, "arm": {"type": "sim"}, "scene": {"name": "calib"}}
        if tactile:
            overrides["tactile"] = {"type": "sim"}
    return load_config(config, overrides)


def board_spec(board: Path | None, cfg: NbsConfig, mock: bool):  # noqa: ANN202 - BoardSpec
    from nbs_edge.calibration.board import BoardSpec

    if board is not None:
        return BoardSpec.load(board)
    if mock:
        b = cfg.sim.board
        return BoardSpec(b.squares_x, b.squares_y, b.square_m, b.marker_m, b.dictionary, "sim.board")
    raise ConfigError("--board: the board spec (board.toml from `nbs-edge calibrate board`) is required")


def emit_json(obj: dict[str, Any], as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(obj))


def exit_error(exc: NbsEdgeError) -> typer.Exit:
    err_console.print(f"[red]error:[/red] {exc}", highlight=False, markup=True)
    return typer.Exit(2)


def make_progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=err_console)


def write_outputs(outputs: list[tuple[Path, bytes]]) -> None:
    """Write every (path, bytes) atomically; if one fails, remove the new files this call made."""
    from nbs_edge.calibration.files import atomic_write_bytes

    made: list[Path] = []
    try:
        for path, data in outputs:
            existed = path.exists()
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, data)
            if not existed:
                made.append(path)
    except OSError as exc:
        for p in made:
            p.unlink(missing_ok=True)
        raise DataError(f"writing {path}: {exc}") from None


def result_settings(config: Path | None, mock: bool, source: Path | None, **options: Any) -> dict[str, Any]:
    """How a result was made (kept in its file beside the commit): config, source and the options."""
    return {"config": str(config) if config else None, "mock": mock, "source": str(source) if source else "live",
            **options}


def json_bytes(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, indent=2) + "\n").encode()


def png_bytes(render: Any) -> bytes:
    """Bytes of a PNG that ``render(path)`` writes (rendered into a temporary folder first)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "figure.png"
        render(p)
        return p.read_bytes()


def skipped_table(skipped: list[Any], title: str) -> Table | None:
    if not skipped:
        return None
    t = Table(title=title)
    t.add_column("view")
    t.add_column("reason")
    for s in skipped:
        t.add_row(s.name, s.reason)
    return t


def print_tables(console: Console, *tables: Table | None) -> None:
    for t in tables:
        if t is not None:
            console.print(t)


def twin_truth(rig: Rig) -> dict[str, Any] | None:
    """What a twin rig's world knows exactly (true lens, hand-eye, board, gel); None on a real rig."""
    return rig.truth.calibration()


def open_rig(cfg: NbsConfig, tactile: bool = False) -> Rig:
    """The configured rig, not yet connected (``async with`` connects it, arm first)."""
    if tactile and cfg.tactile.type == "none":
        raise ConfigError("tactile.type: this command needs the tactile sensor, but tactile.type is 'none'")
    return registry.build_rig(cfg)


async def collect_pose_views(rig: Any, cfg: NbsConfig, spec: Any, opts: Any, what: str,
                              recorder: Any = None) -> tuple[list[Any], list[Any]]:
    """Plan poses around the board, visit them with a progress bar; (captures, failed moves)."""
    from nbs_edge.calibration.session import plan_around_board, visit_poses

    poses = await plan_around_board(rig, cfg, spec, opts)
    if what == "hand-eye":
        from nbs_edge.calibration.handeye import check_pose_set

        check_pose_set([p.T_base_tcp for p in poses])  # refuse a degenerate plan before moving
    with make_progress() as progress:
        task = progress.add_task(f"{what}: {len(poses)} poses", total=len(poses))

        def on_pose(i: int, name: str, status: str) -> None:
            progress.update(task, description=f"{what}: {name} {status}")
            if status != "moving":
                progress.advance(task)

        return await visit_poses(rig.arm, rig.camera, poses, cfg.supervisor.budgets.move_timeout_s,
                                 max(10.0, 5 * cfg.supervisor.budgets.capture_timeout_s), on_pose=on_pose,
                                 recorder=recorder)
