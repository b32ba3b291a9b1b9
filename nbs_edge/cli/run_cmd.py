"""`nbs-edge run`: the whole method on real devices (config), sim twins (--mock) or a recorded capture (--replay)."""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import logging
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from nbs_edge.config import NbsConfig, load_config
from nbs_edge.errors import ConfigError, NbsEdgeError


def build_config(config: Path | None, mock: bool, scene: str | None, replay: Path | None,
                 steps: int | None) -> NbsConfig:
    """The run's config: file (or defaults), then the command-line overrides."""
    overrides: dict[str, Any] = {}
    if mock and replay:
        raise ConfigError("--mock and --replay are exclusive")
    if mock:
        overrides.update(camera={"type": "sim"}, arm={"type": "sim"},
                         priors={"mono_depth": {"type": "sim"}, "masks": {"type": "sim"}})
    if replay is not None:
        if not replay.is_file():
            raise ConfigError(f"--replay: {replay} not found")
        overrides.update(camera={"type": "mcap_replay", "replay_file": str(replay)},
                         arm={"type": "mcap_replay", "replay_file": str(replay)},
                         priors={"mono_depth": {"type": "sim"}, "masks": {"type": "sim"}})
    if scene is not None:
        overrides["scene"] = {"name": scene}
    if steps is not None:
        overrides["train"] = {"steps": steps}
    return load_config(config, overrides)


def summary_table(out: Path, metrics: dict[str, Any]) -> Table:
    t = Table(title=f"nbs-edge run: {out}")
    t.add_column("figure")
    t.add_column("value", justify="right")

    def fmt(v: Any) -> str:
        return f"{v:.4f}" if isinstance(v, float) else str(v)

    for key in ("psnr", "initial_psnr", "ssim", "d_abs", "d_abs_o", "views", "steps", "gaussians", "strategy",
                "overruns", "fallbacks"):
        if key in metrics:
            t.add_row(key, fmt(metrics[key]))
    return t


def run(config: Path | None = typer.Option(None, "--config", "-c", help="TOML config"),
        mock: bool = typer.Option(False, "--mock", help="sim twins on the default scene"),
        scene: str | None = typer.Option(None, "--scene", help="sim scene name (with --mock)"),
        replay: Path | None = typer.Option(None, "--replay", help="replay twins over a recorded capture (MCAP)"),
        out: Path | None = typer.Option(None, "--out", help="session folder (default: <supervisor.out_dir>/<time>)"),
        resume: Path | None = typer.Option(None, "--resume", help="continue the killed run in this session folder"),
        steps: int | None = typer.Option(None, "--steps", help="override train.steps"),
        quiet: bool = typer.Option(False, "--quiet", help="no progress display")) -> None:
    """Run Next Best Sense: initial views, priors, lifting, training, FisherRF selection, report."""
    from nbs_edge.supervisor.runtime import Supervisor

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if resume is not None:
            cfg = load_config(resume / "config.toml")
            out_dir = resume
        else:
            cfg = build_config(config, mock, scene, replay, steps)
            out_dir = out or Path(cfg.supervisor.out_dir) / dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    except NbsEdgeError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    sup = Supervisor(cfg, out_dir, resume=resume is not None, progress=not quiet)
    outcome = asyncio.run(sup.run())
    console = Console()
    if sup.metrics:
        console.print(summary_table(out_dir, sup.metrics))
    console.print(f"report: {out_dir}  ({outcome.reason})")
    if outcome.exit_code != 0:
        typer.echo(f"error: {outcome.reason}", err=True)
    raise typer.Exit(outcome.exit_code)


def register(app: typer.Typer) -> None:
    app.command("run")(run)


def read_metrics(out_dir: Path) -> dict[str, Any]:
    return json.loads((out_dir / "metrics.json").read_text())
