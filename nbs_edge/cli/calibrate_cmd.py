"""`nbs-edge calibrate board|intrinsics|hand-eye|tactile|check`: calibration of the cell (OpenCV underneath).

Frames come from the configured devices (``--mock``: the twins on the ``calib`` scene) or from a
recording (``--from`` an MCAP or an image folder). ``--json`` prints one JSON object last; with
``--mock`` it holds the sim's truth under ``"truth"``. A result over its threshold is reported
but not written unless ``--force`` (exit 1); bad input is a clear error (exit 2) and nothing is
written. Devices are used only through the rig (``registry.build_rig``).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from nbs_edge import registry
from nbs_edge.config import NbsConfig, load_config
from nbs_edge.errors import ConfigError, DataError, NbsEdgeError
from nbs_edge.geometry import FisheyeCamera
from nbs_edge.hal.rig import Rig

app = typer.Typer(help="Calibrate the cell: ChArUco board, camera intrinsics, hand-eye, DenseTact gel.",
                  no_args_is_help=True)
err_console = Console(stderr=True)
CONFIG_OPT = typer.Option(None, "--config", "-c", help="TOML config (defaults when absent)")
MOCK_OPT = typer.Option(False, "--mock", help="the twins on the calib scene (truth printed with --json)")
JSON_OPT = typer.Option(False, "--json", help="print one JSON object last")


# --------------------------------------------------------------------------- shared plumbing


def _config(config: Path | None, mock: bool, tactile: bool = False) -> NbsConfig:
    overrides: dict[str, Any] = {}
    if mock:
        overrides = {"camera": {"type": "sim"}, "arm": {"type": "sim"}, "scene": {"name": "calib"}}
        if tactile:
            overrides["tactile"] = {"type": "sim"}
    return load_config(config, overrides)


def _board(board: Path | None, cfg: NbsConfig, mock: bool):  # noqa: ANN202 - BoardSpec
    from nbs_edge.calibration.board import BoardSpec

    if board is not None:
        return BoardSpec.load(board)
    if mock:
        b = cfg.sim.board
        return BoardSpec(b.squares_x, b.squares_y, b.square_m, b.marker_m, b.dictionary, "sim.board")
    raise ConfigError("--board: the board spec (board.toml from `nbs-edge calibrate board`) is required")


def _emit(obj: dict[str, Any], as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(obj))


def _fail(exc: NbsEdgeError) -> typer.Exit:
    err_console.print(f"[red]error:[/red] {exc}", highlight=False, markup=True)
    return typer.Exit(2)


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=err_console)


def _write_all(outputs: list[tuple[Path, bytes]]) -> None:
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


def _settings(config: Path | None, mock: bool, source: Path | None, **options: Any) -> dict[str, Any]:
    """How a result was made (kept in its file beside the commit): config, source and the options."""
    return {"config": str(config) if config else None, "mock": mock, "source": str(source) if source else "live",
            **options}


def _json_bytes(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, indent=2) + "\n").encode()


def _png_bytes(render: Any) -> bytes:
    """Bytes of a PNG that ``render(path)`` writes (rendered into a temporary folder first)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "figure.png"
        render(p)
        return p.read_bytes()


def _skipped_table(skipped: list[Any], title: str) -> Table | None:
    if not skipped:
        return None
    t = Table(title=title)
    t.add_column("view")
    t.add_column("reason")
    for s in skipped:
        t.add_row(s.name, s.reason)
    return t


def _print(console: Console, *tables: Table | None) -> None:
    for t in tables:
        if t is not None:
            console.print(t)


def _truth(rig: Rig) -> dict[str, Any] | None:
    """What a twin rig's world knows exactly (true lens, hand-eye, board, gel); None on a real rig."""
    return rig.truth.calibration()


def _open_rig(cfg: NbsConfig, tactile: bool = False) -> Rig:
    """The configured rig, not yet connected (``async with`` connects it, arm first)."""
    if tactile and cfg.tactile.type == "none":
        raise ConfigError("tactile.type: this command needs the tactile sensor, but tactile.type is 'none'")
    return registry.build_rig(cfg)


async def _collect_pose_views(rig: Any, cfg: NbsConfig, spec: Any, opts: Any, what: str,
                              recorder: Any = None) -> tuple[list[Any], list[Any]]:
    """Plan poses around the board, visit them with a progress bar; (captures, failed moves)."""
    from nbs_edge.calibration.session import plan_around_board, visit_poses

    poses = await plan_around_board(rig, cfg, spec, opts)
    if what == "hand-eye":
        from nbs_edge.calibration.handeye import check_pose_set

        check_pose_set([p.T_base_tcp for p in poses])  # refuse a degenerate plan before moving
    with _progress() as progress:
        task = progress.add_task(f"{what}: {len(poses)} poses", total=len(poses))

        def on_pose(i: int, name: str, status: str) -> None:
            progress.update(task, description=f"{what}: {name} {status}")
            if status != "moving":
                progress.advance(task)

        return await visit_poses(rig.arm, rig.camera, poses, cfg.supervisor.budgets.move_timeout_s,
                                 max(10.0, 5 * cfg.supervisor.budgets.capture_timeout_s), on_pose=on_pose,
                                 recorder=recorder)


# --------------------------------------------------------------------------- board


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
        raise _fail(exc) from None
    w, h = spec.size_m
    err_console.print(f"board {squares_x}x{squares_y} ({w * 1000:g} x {h * 1000:g} mm), {dictionary}: "
                      + ", ".join(str(p) for p in paths.values()))
    _emit({k: str(v) for k, v in paths.items()} | {"board": spec.to_dict()}, as_json)


# --------------------------------------------------------------------------- intrinsics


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

        rig = _open_rig(cfg)
        async with rig:
            if handheld:
                with _progress() as progress:
                    task = progress.add_task("views", total=n_views)

                    def on_view(name: str, det: Any, kept: int, coverage: float) -> None:
                        seen = f"{det.n} corners" if hasattr(det, "n") else det.reason
                        progress.update(task, completed=kept,
                                        description=f"{name}: {seen}, image covered {coverage:.0%}")

                    images = await handheld_views(rig.camera, BoardDetector(spec), n_views, timeout_s=timeout_s,
                                                  on_view=on_view)
                failed: list[Any] = []
            else:
                caps, failed = await _collect_pose_views(rig, cfg, spec, PoseSetOptions.intrinsics(n_views, seed),
                                                         "intrinsics")
                images = [(c.name, c.frame.color) for c in caps]
            return images, failed, camera_serial(rig.camera, cfg.camera.serial), _truth(rig)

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

    console = Console()
    try:
        cfg = _config(config, mock)
        spec = _board(board, cfg, mock)
        images, failed, device_serial, truth = _intrinsics_views(cfg, spec, source, views, handheld, seed,
                                                                 timeout_s)
        serial = serial or device_serial
        if not serial:
            raise ConfigError("the intrinsics file names the camera serial: give --serial or camera.serial")
        det = detect_views(images, spec)
        det.skipped = [*failed, *det.skipped]
        res = solve_intrinsics(det, spec, model, terms, min_views)  # type: ignore[arg-type]
    except NbsEdgeError as exc:
        raise _fail(exc) from None
    t = Table(title=f"intrinsics: {res.model} ({res.terms}), {res.views_used} views, RMS {res.rms_px:.3f} px")
    t.add_column("view")
    t.add_column("RMS px", justify="right")
    for name, e in res.per_view_px.items():
        t.add_row(name, f"{e:.3f}")
    for name, e in res.rejected.items():
        t.add_row(f"{name} (rejected)", f"{e:.3f}")
    _print(console, t, _skipped_table(res.skipped, "skipped views"))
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
                                          "settings": _settings(config, mock, source, model=model, terms=terms,
                                                                views=views, seed=seed, min_views=min_views,
                                                                max_rms=max_rms, handheld=handheld),
                                          "coverage": res.coverage(), "rejected": res.rejected,
                                          "skipped": {s.name: s.reason for s in res.skipped}})
            _write_all([(report_path, _png_bytes(lambda p: figures.intrinsics_figure(res, p))),
                        (out_path, _json_bytes(data))])
        except NbsEdgeError as exc:
            raise _fail(exc) from None
        console.print(f"wrote {out_path} and {report_path}")
    else:
        console.print(f"[red]RMS {res.rms_px:.3f} px is over --max-rms {max_rms}: nothing written "
                      "(--force writes it anyway)[/red]")
    summary.update(written=bool(accepted or force), file=str(out_path), dist=coeffs,
                   skipped=[s.name for s in res.skipped], rejected=list(res.rejected))
    if truth is not None:
        summary["truth"] = truth["intrinsics"]
    _emit(summary, as_json)
    if not (accepted or force):
        raise typer.Exit(1)


# --------------------------------------------------------------------------- hand-eye


def _parse_cad(text: str) -> np.ndarray:
    from nbs_edge.geometry import make_pose, quat_to_matrix

    parts = text.replace(",", " ").split()
    try:
        v = np.array([float(p) for p in parts])
    except ValueError:
        raise ConfigError(f"--cad: expected 7 numbers X Y Z QX QY QZ QW, got {text!r}") from None
    if v.shape != (7,) or not np.all(np.isfinite(v)):
        raise ConfigError(f"--cad: expected 7 finite numbers X Y Z (m) QX QY QZ QW, got {text!r}")
    return make_pose(quat_to_matrix(v[3:]), v[:3])


def _pose_json(T: np.ndarray) -> dict[str, Any]:
    from nbs_edge.geometry import matrix_to_quat

    return {"translation_m": T[:3, 3].tolist(), "rotation_quat_xyzw": matrix_to_quat(T[:3, :3]).tolist()}


def _hand_eye_inputs(cfg: NbsConfig, spec: Any, source: Path | None, intrinsics: Path | None, n_poses: int,
                     seed: int, record: Path | None) -> tuple[list[Any], list[Any], Any, dict[str, Any] | None]:
    """(poses with image, failed/unreadable views, camera model, truth): from the MCAP or the rig."""
    from nbs_edge.calibration import files, sources

    fixed = files.load_intrinsics(intrinsics).camera if intrinsics is not None else None
    if source is not None:
        pairs, skipped = sources.mcap_pose_pairs(source, cfg.camera.id, cfg.arm.id)
        return pairs, skipped, fixed or pairs[0].intrinsics, None

    async def live() -> tuple[list[Any], list[Any], Any, dict[str, Any] | None]:
        from nbs_edge.calibration.poses import PoseSetOptions
        from nbs_edge.calibration.sources import RecordedPose

        rig = _open_rig(cfg)
        writer = None
        if record is not None:
            from nbs_edge.recording import SessionWriter

            writer = SessionWriter(record, cfg.recording, {"kind": "calibrate hand-eye"})
        try:
            async with rig:
                caps, failed = await _collect_pose_views(rig, cfg, spec, PoseSetOptions.hand_eye(n_poses, seed),
                                                         "hand-eye", writer)
                pairs = [RecordedPose(c.name, c.T_base_tcp, c.frame.color, c.frame.intrinsics) for c in caps]
                return pairs, failed, fixed or rig.camera.intrinsics, _truth(rig)
        finally:
            if writer is not None:
                writer.close()

    return asyncio.run(live())


@app.command("hand-eye")
def hand_eye_cmd(
    board: Path | None = typer.Option(None, "--board", help="board.toml (default with --mock: sim.board)"),
    source: Path | None = typer.Option(None, "--from", help="session MCAP with camera frames and arm states"),
    out: Path | None = typer.Option(None, "--out", "-o", help="hand-eye JSON (default hand_eye.calibration_file "
                                    "or hand_eye.json)"),
    report: Path | None = typer.Option(None, "--report", help="consistency PNG (default: beside --out)"),
    intrinsics: Path | None = typer.Option(None, "--intrinsics", help="intrinsics JSON (default: the camera's)"),
    poses: int = typer.Option(14, "--poses", min=3, help="poses to visit (live)"),
    tool: str = typer.Option("camera", "--tool", help="camera (T_tcp_camera) or tactile (T_tcp_tactile)"),
    cad: str | None = typer.Option(None, "--cad", help="--tool tactile: CAD pose 'X Y Z QX QY QZ QW' of the gel"),
    record: Path | None = typer.Option(None, "--record", help="live: also record the poses and frames (MCAP)"),
    max_mm: float = typer.Option(2.0, "--max-consistency-mm", help="refuse to write above this spread (mm)"),
    max_deg: float = typer.Option(0.5, "--max-consistency-deg", help="refuse to write above this spread (deg)"),
    seed: int = typer.Option(0, "--seed", help="pose-set seed"),
    force: bool = typer.Option(False, "--force", help="write even above the consistency thresholds"),
    config: Path | None = CONFIG_OPT, mock: bool = MOCK_OPT, as_json: bool = JSON_OPT,
) -> None:
    """T_tcp_camera by cv2.calibrateHandEye over a reachable pose set around the board (every method; the
    most consistent one is kept). ``--tool tactile --cad ...`` writes the gel's CAD transform instead."""
    from nbs_edge.calibration import files

    try:
        cfg = _config(config, mock)
        out_path = out or Path(cfg.hand_eye.calibration_file or "hand_eye.json")
        if tool == "tactile":
            _tactile_tool(cfg, cad, out_path, mock, as_json)
            return
        if tool != "camera":
            raise ConfigError(f"--tool must be camera or tactile, got {tool!r}")
        spec = _board(board, cfg, mock)
        pairs, failed, camera, truth = _hand_eye_inputs(cfg, spec, source, intrinsics, poses, seed, record)
        result, names, skipped = _solve_hand_eye(pairs, failed, spec, camera)
    except NbsEdgeError as exc:
        raise _fail(exc) from None
    console = Console()
    t = Table(title=f"hand-eye over {result.poses} poses (board pose spread per OpenCV method)")
    for col in ("method", "translation mm", "rotation deg", "corners mm"):
        t.add_column(col, justify="right" if col != "method" else "left")
    for m, r in result.methods.items():
        if r.consistency is None:
            t.add_row(m, "failed", r.error, "")
        else:
            mark = " *" if m == result.method else ""
            t.add_row(m + mark, f"{r.consistency.translation_mm:.3f}", f"{r.consistency.rotation_deg:.4f}",
                      f"{r.consistency.corners_mm:.3f}")
    _print(console, t, _skipped_table(skipped, "skipped poses"))
    summary: dict[str, Any] = result.summary()
    accepted = result.consistency_mm <= max_mm and result.consistency_deg <= max_deg
    report_path = report or out_path.with_suffix(".png")
    if accepted or force:
        from nbs_edge.calibration import report as figures

        try:
            details = {"method": result.method, "consistency_mm": result.consistency_mm,
                       "consistency_deg": result.consistency_deg, "poses": result.poses,
                       "T_base_board": result.consistency.T_base_board.tolist(), "board": spec.to_dict(),
                       "camera_id": cfg.camera.id, "skipped": {s.name: s.reason for s in skipped},
                       "settings": _settings(config, mock, source, poses=poses, seed=seed, max_mm=max_mm,
                                             max_deg=max_deg, intrinsics=str(intrinsics) if intrinsics else None)}
            data = files.hand_eye_dict(out_path, "camera", result.T_tcp_camera, details)
            _write_all([(report_path, _png_bytes(lambda p: figures.hand_eye_figure(result, names, p))),
                        (out_path, _json_bytes(data))])
        except NbsEdgeError as exc:
            raise _fail(exc) from None
        console.print(f"wrote {out_path} (set hand_eye.calibration_file = \"{out_path}\") and {report_path}")
    else:
        console.print(f"[red]consistency {result.consistency_mm:.3f} mm / {result.consistency_deg:.3f} deg is over "
                      f"{max_mm} mm / {max_deg} deg: nothing written (--force writes it anyway)[/red]")
    summary.update(written=bool(accepted or force), file=str(out_path), poses=result.poses,
                   skipped=[s.name for s in skipped])
    if truth is not None:
        from nbs_edge.calibration.handeye import pose_error

        T_true = np.asarray(truth["T_tcp_camera"])
        err_m, err_deg = pose_error(result.T_tcp_camera, T_true)
        summary["truth"] = _pose_json(T_true) | {"error_mm": 1e3 * err_m, "error_deg": err_deg}
    _emit(summary, as_json)
    if not (accepted or force):
        raise typer.Exit(1)


def _solve_hand_eye(pairs: list[Any], failed: list[Any], spec: Any, camera: Any) -> tuple[Any, list[str], list[Any]]:
    from nbs_edge.calibration.detect import detect_views
    from nbs_edge.calibration.handeye import MIN_POSES, solve_hand_eye
    from nbs_edge.calibration.pnp import board_pose

    det = detect_views([(p.name, p.image) for p in pairs], spec)
    det.skipped = [*failed, *det.skipped]
    det.require(MIN_POSES, "hand-eye")
    by_name = {p.name: p for p in pairs}
    boards = [board_pose(v, spec, camera) for v in det.views]
    A = [by_name[v.name].T_base_tcp for v in det.views]
    return solve_hand_eye(A, [b.T_camera_board for b in boards], spec), [v.name for v in det.views], det.skipped


def _tactile_tool(cfg: NbsConfig, cad: str | None, out_path: Path, mock: bool, as_json: bool) -> None:
    """``--tool tactile``: the gel's CAD transform into the hand-eye file (see the module docstring of files)."""
    from nbs_edge.calibration import files

    if cad is None:
        raise ConfigError("--tool tactile: give the gel centre's CAD pose with --cad 'X Y Z QX QY QZ QW' (m, "
                          "end_effector_link frame); touch calibration needs the tactile depth model")
    T = _parse_cad(cad)
    data = files.hand_eye_dict(out_path, "tactile", T, {"source": "cad"})
    _write_all([(out_path, _json_bytes(data))])
    err_console.print(f"wrote T_tcp_tactile (CAD) into {out_path}")
    summary: dict[str, Any] = {"tool": "tactile", "source": "cad", **_pose_json(T), "written": True,
                               "file": str(out_path)}
    if mock:
        summary["truth"] = _pose_json(np.asarray(cfg.sim.tactile.T_tcp_sensor, dtype=np.float64))
    _emit(summary, as_json)


# --------------------------------------------------------------------------- tactile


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

    console = Console()
    try:
        cfg = _config(config, mock, tactile=True)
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
        raise _fail(exc) from None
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
                                                    "settings": _settings(config, mock, source,
                                                                          gel_edge_deg=gel_edge_deg)})
        ref = tactile.crop_reference(full, crop)
        ok, png = cv2.imencode(".png", cv2.cvtColor(ref, cv2.COLOR_RGB2BGR))
        try:
            _write_all([(ref_path, png.tobytes()), (out_path, _json_bytes(data))])
        except NbsEdgeError as exc:
            raise _fail(exc) from None
        console.print(f"wrote {out_path} and {ref_path}")
    else:
        console.print(f"[red]fisheye RMS {rms:.3f} px is over --max-rms {max_rms}: nothing written[/red]")
    summary: dict[str, Any] = {"center_px": list(full.center), "radius_px": full.radius, "crop_size": crop,
                               "written": bool(accepted or force), "file": str(out_path)}
    if truth is not None:
        summary["truth"] = {"center_px": truth["tactile"]["center_px"], "radius_px": truth["tactile"]["radius_px"]}
    _emit(summary, as_json)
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

        rig = _open_rig(cfg, tactile=True)
        async with rig:
            got = await tactile_frames(rig.tactile, n)
            truth = _truth(rig)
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


# --------------------------------------------------------------------------- check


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

    console = Console()
    try:
        cfg = _config(config, mock)
        spec = _board(board, cfg, mock)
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
        raise _fail(exc) from None
    t = Table(title=f"reprojection with the current calibration (threshold {threshold} px)")
    t.add_column("view")
    t.add_column("RMS px", justify="right")
    t.add_column("")
    for name, e in res.per_view_px.items():
        t.add_row(name, f"{e:.3f}", "[red]over[/red]" if e > threshold else "ok")
    _print(console, t, _skipped_table(res.skipped, "skipped views"))
    console.print(("[green]pass[/green]" if res.passed else "[red]FAIL[/red]") + f": worst {res.worst_px:.3f} px")
    _emit(res.summary(), as_json)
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
        rig = _open_rig(cfg)
        async with rig:
            caps, failed = await _collect_pose_views(rig, cfg, spec, PoseSetOptions.hand_eye(n, seed), "check")
            return [(c.name, c.frame.color) for c in caps], failed, rig.camera.intrinsics

    return asyncio.run(live())


__all__ = ["app"]
