"""Statistics and reports of the next-best-view benchmark: per-method summaries, paired differences with 95 %
confidence intervals, the lambda / reduction study (Kendall tau against the default ranking), markdown and PNG.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench.common import notes_lines, stale_banner
from bench.nbv_run import LAMBDAS, METRICS, grid_key
from nbs_edge.fisher.scoring import REDUCTIONS

METHODS = ["random", "farthest", "fisher-rgb", "fisher-depth", "fisher-combined", "fisher-combined-hessian"]
PAIRS = [("fisher-depth", "random"), ("fisher-depth", "farthest"), ("fisher-depth", "fisher-rgb")]
PAPER_PSNR = {"random": 23.68, "farthest": None, "fisher-rgb": 24.36, "fisher-depth": 24.64, "fisher-combined": 24.73,
              "fisher-combined-hessian": None}
DEFAULT_KEY = grid_key(1e-6, "per_parameter")
NOTES = "nbv_notes.md"  # appended to every nbv table written in bench/results/


def summarise(runs: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """scene -> method -> {metric: mean over seeds, metric_std: population std, n}."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for r in runs:
        out.setdefault(r["scene"], {}).setdefault(r["method"], {})
    for scene, methods in out.items():
        for method in methods:
            rs = [r for r in runs if r["scene"] == scene and r["method"] == method]
            row: dict[str, float] = {"n": len(rs)}
            for k in METRICS:
                vals = np.array([r[k] for r in rs], dtype=float)
                finite = vals[np.isfinite(vals)]
                row[k] = float(finite.mean()) if finite.size else math.nan
                row[f"{k}_std"] = float(finite.std()) if finite.size else math.nan
            methods[method] = row
    return out


def paired_ci(diffs: np.ndarray, level: float = 0.95) -> tuple[float, float] | None:
    """Paired-t confidence interval of the mean of ``diffs`` (None with fewer than 2)."""
    from scipy.stats import t

    n = len(diffs)
    if n < 2:
        return None
    half = float(t.ppf(0.5 + level / 2, n - 1) * diffs.std(ddof=1) / math.sqrt(n))
    return float(diffs.mean()) - half, float(diffs.mean()) + half


def paired(runs: list[dict], scene: str, a: str, b: str, metric: str = "psnr") -> dict | None:
    """PSNR(a) - PSNR(b) on the same seeds: mean, paired-t 95 % CI, sample std, wins."""
    by = {(r["method"], r["seed"]): r[metric] for r in runs if r["scene"] == scene}
    seeds = sorted({s for (m, s) in by if m == a} & {s for (m, s) in by if m == b})
    if not seeds:
        return None
    d = np.array([by[(a, s)] - by[(b, s)] for s in seeds])
    ci = paired_ci(d)
    return {"mean_db": float(d.mean()), "ci95": list(ci) if ci else None,
            "std_db": float(d.std(ddof=1)) if len(d) > 1 else None, "wins": int((d > 0).sum()), "n": len(seeds),
            "excludes_zero": bool(ci and (ci[0] > 0 or ci[1] < 0))}


def kendall_tau(a: list[float | None], b: list[float | None]) -> float | None:
    """Kendall tau between two score lists over the entries scored in both (None below 2)."""
    from scipy.stats import kendalltau

    pairs = [(x, y) for x, y in zip(a, b, strict=True) if x is not None and y is not None]
    if len(pairs) < 2:
        return None
    tau = kendalltau([p[0] for p in pairs], [p[1] for p in pairs]).statistic
    return None if math.isnan(tau) else float(tau)


def ranking_study(runs: list[dict]) -> dict[str, dict]:
    """Per (lambda, reduction): mean Kendall tau of each round's candidate ranking against the default
    (lambda 1e-6, per parameter), and whether it picks the same view, over every round of every fisher run."""
    out: dict[str, dict] = {}
    for red in REDUCTIONS:
        for lam in LAMBDAS:
            key = grid_key(lam, red)
            taus, same = [], []
            for r in runs:
                for rd in r.get("rounds", []):
                    res = rd.get("rescored") or {}
                    if key not in res or DEFAULT_KEY not in res:
                        continue
                    tau = kendall_tau(res[key], res[DEFAULT_KEY])
                    if tau is not None:
                        taus.append(tau)
                    best = [i for i, x in enumerate(res[key]) if x is not None]
                    best_d = [i for i, x in enumerate(res[DEFAULT_KEY]) if x is not None]
                    if best and best_d:
                        same.append(max(best, key=lambda i: res[key][i]) == max(best_d, key=lambda i: res[DEFAULT_KEY][i]))
            out[key] = {"lambda": lam, "reduction": red, "tau_mean": float(np.mean(taus)) if taus else None,
                        "tau_min": float(np.min(taus)) if taus else None, "same_pick": float(np.mean(same)) if same else None,
                        "rounds": len(taus)}
    return out


def dominated_share(runs: list[dict]) -> dict[str, float | None]:
    """Per method: share of rounds whose chosen candidate was dominated by unseen Gaussians (1/lambda)."""
    out: dict[str, list[bool]] = {}
    for r in runs:
        for rd in r.get("rounds", []):
            if "lambda_dominated" in rd:
                out.setdefault(r["method"], []).append(rd["best"] in rd["lambda_dominated"])
    return {m: float(np.mean(v)) for m, v in out.items()}


def cache_savings(runs: list[dict]) -> dict:
    """H_train cache: per round, views computed vs views in H_train, its time, and the rebuild time where
    measured (``time_rebuild``) or estimated from the per-view cost."""
    rows = [(rd["h_train"], rd.get("h_train_rebuild_s")) for r in runs for rd in r.get("rounds", []) if "h_train" in rd]
    if not rows:
        return {}
    per_view = [h["seconds"] / h["views_computed"] for h, _ in rows if h["views_computed"]]
    t_view = float(np.median(per_view)) if per_view else math.nan
    cached = [h["seconds"] for h, _ in rows]
    rebuild = [rb if rb is not None else h["views_total"] * t_view for h, rb in rows]
    return {"rounds": len(rows), "cache_s_mean": float(np.mean(cached)), "rebuild_s_mean": float(np.mean(rebuild)),
            "saved_s_mean": float(np.mean(rebuild) - np.mean(cached)),
            "rebuild_measured": all(rb is not None for _, rb in rows),
            "actions": {a: sum(1 for h, _ in rows if h["action"] == a) for a in ("reused", "carried", "rebuilt")},
            "per_view_s": t_view}


def write_markdown(doc: dict, path: Path) -> None:
    lines = [f"# Next-best-view selection (offline FisherRF), sim scenes {', '.join(doc['scenes'])}", "",
             *stale_banner(doc)]
    lines += [f"{doc['initial_views']} initial views, {doc['views_to_add']} views added (one every "
              f"{doc['select_every']} steps, {doc['candidates']} candidates each from a pool of "
              f"{doc['pool_views']} captured views), {doc['steps']} steps, {doc['width']}x{doc['height']} px, "
              f"{doc['heldout']} held-out views, seeds {doc['seeds']} ({doc.get('split', '?')}), sims "
              f"{doc.get('sims', '?')}, Hessian {doc.get('hessian')}; commit {str(doc.get('commit'))[:10]}; "
              f"{doc.get('minutes', math.nan):.1f} min. Mean +- std (population) over seeds; paired differences "
              "with paired-t 95 % CIs. Paper: Blender bunny, offline, select every 2000 of 15000 steps.", ""]
    for scene, methods in doc["scenes"].items():
        lines += [f"## {scene}", "", "| method | PSNR | SSIM | D-ABS (m) | D-ABS-O (m) | paper PSNR |",
                  "|---|---|---|---|---|---|"]
        for m in METHODS:
            if m not in methods:
                continue
            r = methods[m]
            p = PAPER_PSNR.get(m)
            lines.append(f"| {m} | {r['psnr']:.2f} +- {r['psnr_std']:.2f} | {r['ssim']:.3f} +- {r['ssim_std']:.3f} | "
                         f"{r['d_abs']:.4f} +- {r['d_abs_std']:.4f} | {r['d_abs_o']:.4f} +- {r['d_abs_o_std']:.4f} | "
                         f"{'-' if p is None else f'{p:.2f}'} |")
        lines.append("")
        for name, pr in doc["paired"].get(scene, {}).items():
            ci = pr["ci95"]
            ci_s = "n/a" if ci is None else f"[{ci[0]:+.2f}, {ci[1]:+.2f}]"
            lines.append(f"- {name}: {pr['mean_db']:+.2f} dB, 95 % CI {ci_s}, {pr['wins']}/{pr['n']} seeds won")
        lines.append("")
    if doc.get("dominated"):
        lines += ["Rounds whose pick was dominated by the 1/lambda term of unseen Gaussians: " + ", ".join(
            f"{m} {v:.0%}" for m, v in doc["dominated"].items()), ""]
    cs = doc.get("h_train_cache") or {}
    if cs:
        lines += [f"H_train cache: {cs['cache_s_mean']:.2f} s per round vs {cs['rebuild_s_mean']:.2f} s rebuilt "
                  f"({'measured' if cs['rebuild_measured'] else 'estimated from the per-view cost'}), "
                  f"actions {cs['actions']}.", ""]
    lines += [f"Command: `{doc.get('command')}`", ""]
    lines += notes_lines(path, NOTES)  # the hand-written analysis (what the tables say, what was found and tried)
    path.write_text("\n".join(lines) + "\n")


def write_lambda_markdown(doc: dict, path: Path) -> None:
    lines = ["# FisherRF regulariser and reduction study (development seeds)", "", *stale_banner(doc)]
    lines += [f"Method {doc['method']}, scenes {doc['scenes_list']}, seeds {doc['seeds']}, "
              f"{doc['width']}x{doc['height']} px, {doc['steps']} steps; commit {str(doc.get('commit'))[:10]}. "
              "Kendall tau of each round's candidate ranking against the default (lambda 1e-6, per parameter) on "
              "the same candidates; held-out PSNR of full runs with that setting; paired difference against the "
              "default setting.", "", "| lambda | reduction | tau mean | tau min | same pick | PSNR | vs default (95 % CI) | dominated picks |",
              "|---|---|---|---|---|---|---|---|"]
    for r in doc["grid"].values():
        ci = r.get("vs_default", {}) or {}
        ci_s = "-" if not ci or ci.get("ci95") is None else f"{ci['mean_db']:+.2f} [{ci['ci95'][0]:+.2f}, {ci['ci95'][1]:+.2f}]"

        def f(v: float | None, d: int = 3) -> str:
            return "-" if v is None else f"{v:.{d}f}"

        lines.append(f"| {r['lambda']:g} | {r['reduction']} | {f(r['tau_mean'])} | {f(r['tau_min'])} | "
                     f"{f(r['same_pick'], 2)} | {f(r.get('psnr'), 2)} | {ci_s} | {f(r.get('dominated'), 2)} |")
    lines += ["", f"Command: `{doc.get('command')}`", ""]
    path.write_text("\n".join(lines) + "\n")


def write_plot(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(doc["scenes"])
    fig, axes = plt.subplots(1, len(scenes), figsize=(6.5 * len(scenes), 4.2), squeeze=False)
    for ax, scene in zip(axes[0], scenes, strict=True):
        methods = [m for m in METHODS if m in doc["scenes"][scene]]
        rows = [doc["scenes"][scene][m] for m in methods]
        x = np.arange(len(methods))
        ax.bar(x, [r["psnr"] for r in rows], 0.6, yerr=[r["psnr_std"] for r in rows], capsize=3)
        lo = min(r["psnr"] - r["psnr_std"] for r in rows) - 1.0
        hi = max(r["psnr"] + r["psnr_std"] for r in rows) + 0.5
        ax.set_ylim(max(0.0, lo), hi)
        ax.set_xticks(x, methods, rotation=20, ha="right")
        ax.set_ylabel("held-out PSNR (dB)")
        ax.set_title(f"{scene}: {len(doc['seeds'])} seeds, mean +- std")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
