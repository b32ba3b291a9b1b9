"""Statistics and reports of the Next-Best-Touch benchmark: per-method summaries (the touch.json shape of issue 13),
paired differences with paired-t 95 % confidence intervals, the must-reach checks, Markdown and PNG."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench.common import stale_banner
from bench.nbv_stats import paired_ci
from bench.touch_run import METHODS

SUMMARY_KEYS = ("d_abs_o", "psnr", "surface_err_m", "top_quartile_frac")
LOWER_IS_BETTER = {"d_abs_o": True, "psnr": False, "surface_err_m": True, "top_quartile_frac": False}
PAIRS = [("random-touch", "none"), ("fisher-touch", "none"), ("fisher-touch", "random-touch")]


def _mean(vals: list[float]) -> float:
    v = np.asarray(vals, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


def summarise(runs: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """scene -> method -> {d_abs_o, d_abs_o_std, psnr, surface_err_m, top_quartile_frac} (means over seeds;
    the std is the population std; NaN entries, e.g. no touch seen, are left out)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for scene in dict.fromkeys(r["scene"] for r in runs):
        out[scene] = {}
        for method in [m for m in METHODS if any(r["method"] == m and r["scene"] == scene for r in runs)]:
            rs = [r for r in runs if r["scene"] == scene and r["method"] == method]
            d = np.asarray([r["d_abs_o"] for r in rs], dtype=float)
            d = d[np.isfinite(d)]
            out[scene][method] = {"d_abs_o": _mean([r["d_abs_o"] for r in rs]),
                                  "d_abs_o_std": float(d.std()) if d.size else math.nan,
                                  "psnr": _mean([r["psnr"] for r in rs]),
                                  "surface_err_m": _mean([r["surface_err_m"] for r in rs]),
                                  "top_quartile_frac": _mean([r["top_quartile_frac"] for r in rs])}
    return out


def paired(runs: list[dict], scene: str, a: str, b: str, metric: str) -> dict | None:
    """metric(a) - metric(b) over the seeds both have (finite): mean, paired-t 95 % CI, how many seeds a did better."""
    by = {(r["method"], r["seed"]): r[metric] for r in runs if r["scene"] == scene}
    seeds = sorted(s for (m, s), v in by.items() if m == a and (b, s) in by
                   and math.isfinite(v) and math.isfinite(by[(b, s)]))
    if not seeds:
        return None
    d = np.array([by[(a, s)] - by[(b, s)] for s in seeds])
    ci = paired_ci(d)
    better = int((d < 0).sum() if LOWER_IS_BETTER[metric] else (d > 0).sum())
    return {"mean": float(d.mean()), "ci95": list(ci) if ci else None, "n": len(seeds), "better": better,
            "excludes_zero": bool(ci and (ci[0] > 0 or ci[1] < 0)), "seeds": seeds, "diffs": d.tolist()}


def paired_all(runs: list[dict]) -> dict[str, dict[str, dict[str, dict]]]:
    """scene -> "a-vs-b" -> metric -> paired difference."""
    out: dict[str, dict[str, dict[str, dict]]] = {}
    for scene in dict.fromkeys(r["scene"] for r in runs):
        out[scene] = {}
        for a, b in PAIRS:
            metrics = SUMMARY_KEYS if b != "none" else ("d_abs_o", "psnr", "surface_err_m")
            got = {m: p for m in metrics if (p := paired(runs, scene, a, b, m)) is not None}
            if got:
                out[scene][f"{a}-vs-{b}"] = got
    return out


def must_reach(pairs: dict) -> dict[str, dict]:
    """Issue 13's checks: on mirror-like touches reduce D-ABS-O against none in every seed; fisher vs random."""
    out: dict[str, dict] = {}
    mirror = pairs.get("mirror-like", {})
    for method in ("random-touch", "fisher-touch"):
        p = mirror.get(f"{method}-vs-none", {}).get("d_abs_o")
        if p:
            out[f"mirror-like: {method} reduces D-ABS-O vs none in every seed"] = {
                "met": p["better"] == p["n"], "seeds_better": p["better"], "n": p["n"]}
    for scene, sp in pairs.items():
        for metric in ("d_abs_o", "top_quartile_frac"):
            p = sp.get("fisher-touch-vs-random-touch", {}).get(metric)
            if p:
                out[f"{scene}: fisher-touch beats random-touch on {metric}"] = {
                    "mean": p["mean"], "ci95": p["ci95"], "better": p["better"], "n": p["n"],
                    "significant": p["excludes_zero"] and (p["mean"] < 0) == LOWER_IS_BETTER[metric]}
    return out


def touches_made(runs: list[dict], scene: str) -> dict[str, str]:
    """method -> "made/asked" touches summed over the seeds of ``scene``."""
    out: dict[str, str] = {}
    for m in METHODS:
        rs = [r for r in runs if r["scene"] == scene and r["method"] == m]
        if rs:
            out[m] = f"{sum(r['touches'] for r in rs)}/{sum(len(r['rounds']) for r in rs)}"
    return out


def no_touch_notes(runs: list[dict], scene: str) -> list[str]:
    """Why rounds of ``scene`` made no touch: no reachable candidate (and how much of the model's object surface
    lay below the table plane), or every attempt missing or touching early."""
    empty = [rd for r in runs if r["scene"] == scene for rd in r["rounds"] if not rd["candidates"]]
    missed = [rd for r in runs if r["scene"] == scene for rd in r["rounds"] if rd["candidates"] and "chosen" not in rd]
    notes = []
    if empty:
        pts = sum(rd.get("surface_points", 0) for rd in empty)
        below = sum(rd.get("surface_below_table", 0) for rd in empty)
        notes.append(f"{len(empty)} rounds had no reachable candidate: the model's object surface had {pts} points "
                     f"over those rounds, {below} of them below the table plane")
    if missed:
        notes.append(f"{len(missed)} rounds made no touch: every attempt was " +
                     ", ".join(sorted({a for rd in missed for a in rd["attempts"]}) or {"none"}))
    return notes


def _ci(p: dict, scale: float = 1.0, digits: int = 2) -> str:
    ci = p.get("ci95")
    ci_s = "n/a" if ci is None else f"[{ci[0] * scale:+.{digits}f}, {ci[1] * scale:+.{digits}f}]"
    return f"{p['mean'] * scale:+.{digits}f}, 95 % CI {ci_s}, better in {p['better']}/{p['n']}"


UNITS = {"d_abs_o": (1e3, "mm"), "psnr": (1.0, "dB"), "surface_err_m": (1e3, "mm"), "top_quartile_frac": (1.0, "")}


def write_markdown(doc: dict, path: Path) -> None:
    sz = doc.get("sizes", {})
    lines = ["# Next Best Touch: touches after a fixed vision phase (offline, sim twins)", "", *stale_banner(doc),
             f"{sz.get('vision_views')} vision views trained {sz.get('vision_steps')} steps (the same for every "
             f"method), then {doc['touches']} touches, one every {sz.get('select_touch_every')} steps "
             f"({sz.get('candidates')} candidates each), {sz.get('tail_steps')} steps after the last; "
             f"{sz.get('width')}x{sz.get('height')} px, {sz.get('eval_views')} held-out views; seeds {doc['seeds']} "
             f"({doc.get('split', '?')}); parameters {doc.get('params') or 'defaults'}; commit "
             f"{str(doc.get('commit'))[:10]}; {doc.get('minutes', math.nan):.1f} min. Means over seeds (D-ABS-O +- "
             "population std); paired differences with paired-t 95 % CIs. Touches are emulated on the twin's gel "
             "(no arm motion). Top-quartile fraction: the share of touches whose pre-touch local object depth error "
             "is in the top quartile of that error at true-surface samples.", ""]
    for scene, methods in doc["scenes"].items():
        pre = doc.get("pre_touch", {}).get(scene, {})
        lines += [f"## {scene}", "", f"Before the touches (vision phase): D-ABS-O {pre.get('d_abs_o', math.nan) * 1e3:.2f}"
                  f" mm, PSNR {pre.get('psnr', math.nan):.2f} dB, surface error "
                  f"{pre.get('surface_err_m', math.nan) * 1e3:.2f} mm (means over seeds).", "",
                  "| method | D-ABS-O (mm) | PSNR (dB) | surface error (mm) | top-quartile fraction | touches made |",
                  "|---|---|---|---|---|---|"]
        made = touches_made(doc.get("runs", []), scene)
        for m in METHODS:
            if m in methods:
                r = methods[m]
                tq = "-" if not math.isfinite(r["top_quartile_frac"]) else f"{r['top_quartile_frac']:.2f}"
                lines.append(f"| {m} | {r['d_abs_o'] * 1e3:.2f} +- {r['d_abs_o_std'] * 1e3:.2f} | {r['psnr']:.2f} | "
                             f"{r['surface_err_m'] * 1e3:.2f} | {tq} | {made.get(m, '-')} |")
        lines.append("")
        lines += [f"- {note}" for note in no_touch_notes(doc.get("runs", []), scene)]
        for label, metrics in doc["paired"].get(scene, {}).items():
            for metric, p in metrics.items():
                scale, unit = UNITS[metric]
                lines.append(f"- {label}, {metric}: {_ci(p, scale)} {unit}".rstrip())
        lines.append("")
    lines += ["## Must reach (issue 13)", ""]
    for name, v in doc.get("must_reach", {}).items():
        lines.append(f"- {name}: {v}")
    lines += ["", f"Command: `{doc.get('command')}`", ""]
    notes = path.parent / "touch_notes.md"
    if notes.is_file():
        lines += [notes.read_text().rstrip(), ""]
    path.write_text("\n".join(lines) + "\n")


def write_plot(doc: dict, maps: dict[str, dict], path: Path) -> None:
    """Per scene: the pre-touch object depth-error map of one held-out view with the touches of the first seed
    (random o, fisher x), and D-ABS-O and top-quartile fraction per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(doc["scenes"])
    fig, axes = plt.subplots(len(scenes), 3, figsize=(14, 4.0 * len(scenes)), squeeze=False)
    for row, scene in zip(axes, scenes, strict=True):
        mp = maps.get(scene)
        ax = row[0]
        if mp is not None:
            err = np.array([[math.nan if x is None else x for x in r] for r in mp["map"]], dtype=float)
            im = ax.imshow(err * 1e3, cmap="viridis")
            fig.colorbar(im, ax=ax, fraction=0.046, label="pre-touch object depth error (mm)")
            for method, marker, color in (("random-touch", "o", "tab:blue"), ("fisher-touch", "x", "tab:red")):
                uv = np.asarray(mp["touch_uv"].get(method, []), dtype=float).reshape(-1, 2)
                if len(uv):
                    style = {"facecolors": "none", "edgecolors": color} if marker == "o" else {"c": color}
                    ax.scatter(uv[:, 0] - 0.5, uv[:, 1] - 0.5, marker=marker, s=40, label=method, **style)
            ax.legend(fontsize=7, loc="lower right")
            ax.set_title(f"{scene}, seed {mp['seed']}, {mp['view']}: touches over the error map", fontsize=9)
        ax.axis("off")
        methods = [m for m in METHODS if m in doc["scenes"][scene]]
        vals = [doc["scenes"][scene][m] for m in methods]
        x = np.arange(len(methods))
        row[1].bar(x, [v["d_abs_o"] * 1e3 for v in vals], 0.6, yerr=[v["d_abs_o_std"] * 1e3 for v in vals], capsize=3)
        row[1].set_xticks(x, methods)
        row[1].set(ylabel="held-out D-ABS-O (mm)", title=f"{scene}: {len(doc['seeds'])} seeds, mean +- std")
        tq = [v["top_quartile_frac"] for v in vals]
        row[2].bar(x, [0 if not math.isfinite(t) else t for t in tq], 0.6, color="tab:orange")
        row[2].axhline(0.25, color="k", lw=0.8, ls="--", label="chance (0.25)")
        row[2].set_xticks(x, methods)
        row[2].set(ylim=(0, 1), ylabel="touches in the top error quartile", title="where the touches went")
        row[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
