"""``report/index.html``: one page with the run's figures, its metrics table and its config, readable
offline (relative links, no scripts, no network)."""

from __future__ import annotations

import datetime as dt
import html
import math
from typing import Any

from nbs_edge.config import NbsConfig, config_to_toml
from nbs_edge.storage import atomic_write_text
from nbs_edge.supervisor.session import SessionPaths

# (file in report/, caption): shown in this order when present
FIGURES = [
    ("turntable.gif", "The final model, turning: rendered on the ring of the held-out views."),
    ("renders_vs_gt.png", "Held-out views: render, ground truth and their error; depth on one scale in metres."),
    ("heldout_psnr.png", "Held-out PSNR during training (cheap: a few views) and at the end (all of them)."),
    ("selection_scores.png", "Each selection round: every candidate's FisherRF score, and the view it took."),
    ("uncertainty.png", "Where the model is least certain: FisherRF uncertainty on the object, over the image."),
    ("views_on_sphere.png", "The views around the object: initial, chosen in order, held-out; candidates as dots."),
    ("training_curves.png", "Training loss and model size; red lines: a view was added."),
]
# (metrics.json key, label, unit or format hint)
METRICS = [
    ("psnr", "held-out PSNR", "dB"), ("initial_psnr", "held-out PSNR before the first selection", "dB"),
    ("ssim", "held-out SSIM", ""), ("lpips", "held-out LPIPS", ""), ("d_abs", "depth error D-ABS", "m"),
    ("d_abs_o", "depth error on the object D-ABS-O", "m"), ("views", "views trained on", ""),
    ("steps", "training steps", ""), ("gaussians", "Gaussians", ""), ("strategy", "selection strategy", ""),
    ("heldout_views", "held-out views", ""), ("overruns", "budget overruns", ""), ("fallbacks", "fallbacks", ""),
    ("steps_per_s_during_acquisition", "training steps/s during acquisition", "1/s"),
    ("pose_error_max_m", "largest camera pose mismatch", "m"),
]
LINKS = [("../model.ply", "model.ply (3DGS PLY, base frame)"), ("../cameras.json", "cameras.json (INRIA layout)"),
         ("../session.mcap", "session.mcap (open in Foxglove)"), ("../metrics.json", "metrics.json")]


def _fmt(v: Any, unit: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "&ndash;"
    if isinstance(v, float):
        text = f"{v:.4g}"
    elif isinstance(v, list):
        text = ", ".join(f"{x:.3g}" if isinstance(x, float) else str(x) for x in v) or "&ndash;"
    else:
        text = html.escape(str(v))
    return f"{text} {unit}".strip()


def report_html(metrics: dict[str, Any], cfg: NbsConfig, figures: list[tuple[str, str]], title: str) -> str:
    """The page's HTML: ``figures`` are (file, caption) pairs relative to the page."""
    rows = "\n".join(f"<tr><th>{html.escape(label)}</th><td>{_fmt(metrics.get(key), unit)}</td></tr>"
                     for key, label, unit in METRICS if key in metrics)
    extra = sorted(set(metrics) - {k for k, _, _ in METRICS} - {"per_view", "view_steps", "selection_s"})
    rows += "\n".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(metrics[k], '')}</td></tr>" for k in extra)
    figs = "\n".join(f'<figure><img src="{html.escape(f)}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}'
                     "</figcaption></figure>" for f, c in figures)
    links = " &middot; ".join(f'<a href="{h}">{html.escape(t)}</a>' for h, t in LINKS)
    config = html.escape(config_to_toml(cfg, secrets=True))
    stamp = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 1100px; margin: 1.5em auto; padding: 0 1em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }} th, td {{ padding: 3px 12px; border-bottom: 1px solid #ddd; }}
th {{ text-align: left; font-weight: 500; }} td {{ font-variant-numeric: tabular-nums; }}
figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; border: 1px solid #eee; }}
figcaption {{ color: #555; font-size: 0.9em; }} pre {{ background: #f6f6f6; padding: 1em; overflow: auto; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{links}</p>
<h2>Results</h2>
<table>
{rows}
</table>
<h2>Figures</h2>
{figs}
<h2>Configuration</h2>
<details><summary>the effective config of this run (secrets masked)</summary><pre>{config}</pre></details>
<p><small>written {stamp} by nbs-edge</small></p>
</body></html>
"""


def write_report(paths: SessionPaths, metrics: dict[str, Any], cfg: NbsConfig) -> Any:
    """``report/index.html`` with the figures that exist in ``report/``."""
    present = [(f, c) for f, c in FIGURES if (paths.report / f).is_file()]
    text = report_html(metrics, cfg, present, f"nbs-edge run {paths.root.name} ({cfg.scene.name})")
    path = paths.report / "index.html"
    atomic_write_text(path, text, what="report")
    return path
