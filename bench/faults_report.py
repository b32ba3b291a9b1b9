"""The fault matrix as people read it: a markdown table and a PNG (one bar per fault, its seconds, green
where it held, red where it broke)."""

from __future__ import annotations

from pathlib import Path

from bench.common import stale_banner


def _cell(v: object) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    return str(v)


def write_markdown(doc: dict, path: Path) -> None:
    la, lb = doc["load_avg_start"], doc["load_avg_end"]
    lines = ["# Fault matrix (issue 18)", "", *stale_banner(doc),
             f"**{doc['held']} of {doc['total']} held.** Commit {str(doc['commit'])[:10]}; "
             f"{doc['seconds'] / 60:.1f} min on {doc['cpus']} cores, {doc['config']['jobs']} case(s) at a time; "
             f"load average (1/5/15 min) {la[0]:.1f}/{la[1]:.1f}/{la[2]:.1f} at the start, "
             f"{lb[0]:.1f}/{lb[1]:.1f}/{lb[2]:.1f} at the end. CPU time of the cases (the bench process and the "
             f"runs it waited for): {doc.get('cpu_seconds', 0) / 60:.1f} min, which hardly grows with the load: on "
             "2 quiet cores the matrix needs at least half of it as wall time, plus the runs' waits.", "",
             "Touches: the fault runs use tiny configs without a touch phase (supervisor.touches_to_add = 0), so "
             "every run row counts 0 touches before and after; the touch stage's own faults (silent sensor, NaN "
             "depth, contact during the standoff, a recorded touch restored by resume) are tests in "
             "tests/hil/test_touch_run.py and tests/touch/.", "",
             "Held: exit code as the issue asks, arm stopped first where it was moving, no view, touch or message "
             "recorded before the fault missing after it (messages per file, counted by the independent `mcap` "
             "reader), and every behaviour check passed. n/a: not applicable to the row (no arm moving, no "
             "recording).", "",
             "| fault | injected | exit | arm stopped first | messages before -> after (lost) | views before -> "
             "after (lost) | held | s |", "|---|---|---|---|---|---|---|---|"]
    for r in doc["faults"]:
        msgs = "n/a" if r["lost_messages"] is None else \
            f"{r['messages_before']} -> {r['messages_after']} ({r['lost_messages']})"
        views = "n/a" if r["lost_views"] is None else f"{r['views_before']} -> {r['views_after']} ({r['lost_views']})"
        held = "held" if r["held"] else "**BROKE**: " + "; ".join(r["broke_because"])
        lines.append(f"| {r['name']} | {r['injected']} | {_cell(r['exit_code'])} | {_cell(r['arm_stopped_first'])} "
                     f"| {msgs} | {views} | {held} | {r['seconds']:.1f} |")
    lines += ["", "## Details", ""]
    for r in doc["faults"]:
        checks = ", ".join(f"{k}: {'ok' if v else 'FAILED'}" for k, v in r["checks"].items())
        lines.append(f"- **{r['name']}**: {r['detail'] or '-'}" + (f" Checks: {checks}." if checks else ""))
    lines += ["", f"Command: `{doc['command']}`", ""]
    path.write_text("\n".join(lines) + "\n")


def write_plot(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = doc["faults"]
    fig, ax = plt.subplots(figsize=(9, 0.28 * len(rows) + 1.4))
    names = [r["name"] for r in rows][::-1]
    secs = [r["seconds"] for r in rows][::-1]
    colours = ["#3a923a" if r["held"] else "#c0392b" for r in rows][::-1]
    ax.barh(names, secs, color=colours)
    for y, r in enumerate(rows[::-1]):
        ax.text(secs[y], y, "  held" if r["held"] else "  BROKE", va="center", fontsize=7)
    ax.set_xlabel("seconds (the whole case: injection, the run that meets it, any resume)")
    la = doc["load_avg_start"]
    ax.set_title(f"Fault matrix: {doc['held']} of {doc['total']} held, {doc['seconds'] / 60:.1f} min, "
                 f"commit {str(doc['commit'])[:10]}, load {la[0]:.1f} on {doc['cpus']} cores", fontsize=9)
    ax.tick_params(axis="y", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
