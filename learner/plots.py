"""PNG plots of training runs (thesis Figs. 4.2-4.4) with matplotlib's Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from learner.files import atomic_path  # noqa: E402

COLORS = {"creps": "tab:blue", "ereps": "tab:orange"}


def plot_learning_curves(runs: dict[str, dict], key: str, ylabel: str, path: Path, title: str) -> Path:
    """Mean and standard deviation over seeds of ``key`` per iteration, one curve per algorithm.
    ``runs[algo][key]`` is a list (seeds) of lists (iterations)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for algo, summary in runs.items():
        values = np.asarray(summary[key], dtype=float)
        it = np.arange(1, values.shape[1] + 1)
        mean, std = values.mean(axis=0), values.std(axis=0)
        ax.plot(it, mean, color=COLORS.get(algo), label=f"{algo.upper()} ({values.shape[0]} seeds)")
        ax.fill_between(it, mean - std, mean + std, color=COLORS.get(algo), alpha=0.25)
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def plot_stiffness_profiles(profiles: list[dict], path: Path, title: str) -> Path:
    """Stiffness norm over time per context (thesis Fig. 4.4): learned (solid), fixed (dotted).
    Each profile: ``context``, ``trace``, ``period_s``, ``kind`` ('learned' or 'fixed')."""
    fig, ax = plt.subplots(figsize=(6, 4))
    contexts = sorted({p["context"] for p in profiles})
    cmap = plt.get_cmap("viridis")
    for p in profiles:
        color = cmap(contexts.index(p["context"]) / max(len(contexts) - 1, 1))
        t = np.arange(len(p["trace"])) * p["period_s"]
        ax.plot(t, p["trace"], color=color, linestyle="-" if p["kind"] == "learned" else ":",
                label=f"{p['kind']}, mu={p['context']:.1f}")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("||S_bar|| (N/m)")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path
