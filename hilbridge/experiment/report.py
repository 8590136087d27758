"""``report.md``: the measured table of the experiment and the claims, from a summary dict."""

from __future__ import annotations

from pathlib import Path


def claims_table(summary: dict) -> str:
    lines = ["| claim | measured | threshold | holds |", "|---|---|---|---|"]
    for c in summary.get("claims", []):
        lines.append(f"| {c['claim']} | {c['measured']} | {c['threshold']} | {'yes' if c['passed'] else 'NO'} |")
    return "\n".join(lines)


def rms_table(summary: dict) -> str:
    runs = summary["runs"]
    n_periods = max(len(r["rms_s_per_period"]) for r in runs.values())
    head = "| law | " + " | ".join(f"period {k + 1}" for k in range(n_periods)) + " |"
    lines = [head, "|---|" + "---|" * n_periods]
    for law, r in runs.items():
        cells = [", ".join(f"{x:.4f}" for x in per) for per in r["rms_s_per_period"]]
        lines.append(f"| {law} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def p_hat_table(summary: dict) -> str:
    names = summary["unknown_parameters"]
    lines = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names),
             "| true | " + " | ".join(f"{x:.4f}" for x in summary["p_true_unknown"]) + " |"]
    r = summary["runs"].get("adaptive")
    if r:
        for k, p in enumerate(r["p_hat_per_period"]):
            lines.append(f"| end of period {k + 1} | " + " | ".join(f"{x:.4f}" for x in p) + " |")
    return "\n".join(lines)


def write_report(path: Path, summary: dict) -> None:
    figs = summary.get("figures", [])
    parts = [
        "# hilbridge: the paper's experiment, measured",
        "",
        f"Config `{summary['config']}`, transport `{summary['transport']}`, control period "
        f"{summary['period_s'] * 1e3:g} ms, trajectory period {summary['trajectory_period_s']:g} s, "
        f"{summary['periods']} periods ({summary['cycles']} cycles per run); K_a = {summary['ka_scale']:g} x published. "
        f"Frames on the bus: {summary.get('frames', 0)}, deadline misses: {summary.get('deadline_misses', 0)}.",
        "",
        "## Claims",
        "",
        claims_table(summary),
        "",
        "## RMS of s per period (rad/s, per joint)",
        "",
        rms_table(summary),
        "",
        "## Estimated unknown load parameters (adaptive law)",
        "",
        p_hat_table(summary),
        "",
        "Units: m in kg, mc_* in kg m, I_* in kg m^2, about the last joint's frame.",
        "",
        "## Figures",
        "",
        *[f"![{f}]({f})" for f in figs],
        "",
    ]
    path.write_text("\n".join(parts))
