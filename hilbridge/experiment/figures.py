"""The paper's figures 2-5 (and the baseline's s) as PNG, with matplotlib's Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hilbridge.experiment.runner import RunResult  # noqa: E402
from hilbridge.trajectory import SumOfSines  # noqa: E402


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def _plot_s(res: RunResult, title: str, path: Path, ylim: float | None, names) -> str:
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for j in range(res.s.shape[1]):
        ax.plot(res.t, res.s[:, j], lw=0.8, label=names[j])
    for k in range(1, int(res.t[-1] // res.trajectory_period_s) + 1):
        ax.axvline(k * res.trajectory_period_s, color="0.8", lw=0.6)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("s (rad/s)")
    ax.set_title(title)
    if ylim:
        ax.set_ylim(-ylim, ylim)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    return _save(fig, path)


def write_figures(out: Path, traj: SumOfSines, results: dict[str, RunResult], robot) -> list[str]:
    names = []
    t = np.linspace(0.0, traj.period_s, 2000)
    q, _, _ = traj.sample(t)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for j in range(q.shape[1]):
        ax.plot(t, q[:, j], label=robot.joint_names[j])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("q_d (rad)")
    ax.set_title("Fig. 2: desired trajectory (one period; 0 = outstretched)")
    ax.grid(alpha=0.3)
    ax.legend()
    names.append(_save(fig, out / "fig2_desired_trajectory.png"))
    ylim = None
    if "nonadaptive" in results:
        ylim = 1.1 * float(np.max(np.abs(results["nonadaptive"].s)))
        names.append(_plot_s(results["nonadaptive"], "Fig. 3: tracking error s without adaptation",
                             out / "fig3_s_nonadaptive.png", ylim, robot.joint_names))
    if "adaptive" in results:
        names.append(_plot_s(results["adaptive"], "Fig. 4: tracking error s with adaptation (same scale as fig. 3)",
                             out / "fig4_s_adaptive.png", ylim, robot.joint_names))
        res = results["adaptive"]
        fig, grid = plt.subplots(1, res.p_hat.shape[1], figsize=(10, 3.2), squeeze=False)
        axes = grid[0]
        for i, ax in enumerate(axes):
            ax.plot(res.t, res.p_hat[:, i], label="estimate")
            ax.axhline(robot.p_true_unknown[i], color="k", ls="--", lw=0.8, label="true")
            unit = {"m": "kg"}.get(robot.unknown_names[i], "kg m" if robot.unknown_names[i].startswith("mc") else "kg m²")
            ax.set_title(f"{robot.unknown_names[i]} ({unit})")
            ax.set_xlabel("t (s)")
            ax.grid(alpha=0.3)
        axes[0].legend()
        fig.suptitle("Fig. 5: evolution of p_hat_unknown")
        names.append(_save(fig, out / "fig5_p_hat.png"))
    if "baseline" in results:
        names.append(_plot_s(results["baseline"], "Baseline (16): tracking error s", out / "fig_s_baseline.png", ylim, robot.joint_names))
    return names
