"""`nbs-edge calibrate hand-eye`: the camera (or tactile tool) pose on the TCP from poses around a board."""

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

        rig = open_rig(cfg)
        writer = None
        if record is not None:
            from nbs_edge.recording import SessionWriter

            writer = SessionWriter(record, cfg.recording, {"kind": "calibrate hand-eye"})
        try:
            async with rig:
                caps, failed = await collect_pose_views(rig, cfg, spec, PoseSetOptions.hand_eye(n_poses, seed),
                                                         "hand-eye", writer)
                pairs = [RecordedPose(c.name, c.T_base_tcp, c.frame.color, c.frame.intrinsics) for c in caps]
                return pairs, failed, fixed or rig.camera.intrinsics, twin_truth(rig)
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
        cfg = load_calibrate_config(config, mock)
        out_path = out or Path(cfg.hand_eye.calibration_file or "hand_eye.json")
        if tool == "tactile":
            _tactile_tool(cfg, cad, out_path, mock, as_json)
            return
        if tool != "camera":
            raise ConfigError(f"--tool must be camera or tactile, got {tool!r}")
        spec = board_spec(board, cfg, mock)
        pairs, failed, camera, truth = _hand_eye_inputs(cfg, spec, source, intrinsics, poses, seed, record)
        result, names, skipped = _solve_hand_eye(pairs, failed, spec, camera)
    except NbsEdgeError as exc:
        raise exit_error(exc) from None
    console = err_console if as_json else Console()  # --json: stdout holds the JSON alone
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
    print_tables(console, t, skipped_table(skipped, "skipped poses"))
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
                       "settings": result_settings(config, mock, source, poses=poses, seed=seed, max_mm=max_mm,
                                             max_deg=max_deg, intrinsics=str(intrinsics) if intrinsics else None)}
            data = files.hand_eye_dict(out_path, "camera", result.T_tcp_camera, details)
            write_outputs([(report_path, png_bytes(lambda p: figures.hand_eye_figure(result, names, p))),
                        (out_path, json_bytes(data))])
        except NbsEdgeError as exc:
            raise exit_error(exc) from None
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
    emit_json(summary, as_json)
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
    write_outputs([(out_path, json_bytes(data))])
    err_console.print(f"wrote T_tcp_tactile (CAD) into {out_path}")
    summary: dict[str, Any] = {"tool": "tactile", "source": "cad", **_pose_json(T), "written": True,
                               "file": str(out_path)}
    if mock:
        summary["truth"] = _pose_json(np.asarray(cfg.sim.tactile.T_tcp_sensor, dtype=np.float64))
    emit_json(summary, as_json)
