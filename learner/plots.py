"""PNG plots of training runs (thesis Figs. 4.2-4.4) with matplotlib's Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gateway.files import atomic_path  # noqa: E402

COLORS = {"creps": "tab:blue", "ereps": "tab:orange"}


def _save(fig, path: Path) -> Path:
    """Lay ``fig`` out, write it to ``path`` as a PNG (atomically) and close it."""
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def _mean_and_sd(ax, runs: dict[str, dict], key: str) -> None:
    """One curve per algorithm: the mean over seeds of ``runs[algo][key]`` per iteration
    (iteration 0 the initial policy) in a band of one standard deviation, a success rate's
    band clipped to [0, 1]."""
    for algo, summary in runs.items():
        values = np.asarray(summary[key], dtype=float)
        it = np.arange(values.shape[1])
        mean, std = values.mean(axis=0), values.std(axis=0)
        low, high = mean - std, mean + std
        if "success" in key:
            low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
        ax.plot(it, mean, color=COLORS.get(algo), label=f"{algo.upper()} ({values.shape[0]} seeds)")
        ax.fill_between(it, low, high, color=COLORS.get(algo), alpha=0.25)


def plot_learning_curves(runs: dict[str, dict], key: str, ylabel: str, path: Path, title: str) -> Path:
    """Mean and standard deviation over seeds of ``key`` per iteration, one curve per algorithm.
    ``runs[algo][key]`` is a list (seeds) of lists (iterations)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    _mean_and_sd(ax, runs, key)
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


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
    return _save(fig, path)


def plot_training_figure(runs: dict[str, dict], path: Path, title: str) -> Path:
    """Thesis Figs. 4.2 / 4.3: (a) evaluation return and (b) success rate per iteration, mean and
    standard deviation over seeds, one curve per algorithm, iteration 0 the initial policy."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in zip(axes, ("eval_return", "eval_success"), ("(a) evaluation return", "(b) success rate")):
        _mean_and_sd(ax, runs, key)
        ax.set_xlabel("iteration (10 rollouts each; 0 = initial policy)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[1].set_ylim(-0.05, 1.05)
    axes[0].legend()
    fig.suptitle(title)
    return _save(fig, path)


def _padded(traces: list[list[float]]) -> np.ndarray:
    """Traces of different lengths as rows padded with NaN (an episode ends when it seats)."""
    n = max(len(t) for t in traces)
    out = np.full((len(traces), n), np.nan)
    for i, t in enumerate(traces):
        out[i, : len(t)] = t
    return out


def plot_stiffness_over_seeds(learned: dict[float, list[list[float]]], fixed: dict[float, list[float]],
                              period_s: float, path: Path, title: str) -> Path:
    """Thesis Fig. 4.4: ``||S_bar||`` over time per context, the learned controllers' mean over
    seeds (solid; each seed faint; a seed's trace ends when it seats) against the hand-tuned
    fixed gains (dotted)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    contexts = sorted(learned)
    cmap = plt.get_cmap("viridis")
    for i, mu in enumerate(contexts):
        color = cmap(i / max(len(contexts) - 1, 1))
        rows = _padded(learned[mu])
        t = np.arange(rows.shape[1]) * period_s
        for row in rows:
            ax.plot(t, row, color=color, alpha=0.15, linewidth=0.7)
        counts = np.sum(~np.isnan(rows), axis=0)
        mean = np.where(counts > 0, np.nansum(rows, axis=0) / np.maximum(counts, 1), np.nan)
        ax.plot(t, mean, color=color, label=f"learned, mu={mu:.1f}")
        ft = np.arange(len(fixed[mu])) * period_s
        ax.plot(ft, fixed[mu], color=color, linestyle=":", label=f"fixed, mu={mu:.1f}")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("||S_bar(x)|| (N/m)")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def plot_insertion_times(times: dict[str, dict[str, dict[str, float | None]]], path: Path, title: str) -> Path:
    """Thesis Fig. 4.5: time to seat per context, learned (mean over seeds) against the fixed
    gains, one panel per task; ``times[task][kind][context]`` in seconds (None: never seated)."""
    fig, axes = plt.subplots(1, len(times), figsize=(max(7, 5 * len(times)), 4), squeeze=False)
    for ax, (task, kinds) in zip(axes[0], times.items()):
        contexts = sorted(kinds["fixed"], key=float)
        x = np.arange(len(contexts) + 1)
        for offset, (kind, color) in zip((-0.2, 0.2), (("learned", "tab:blue"), ("fixed", "tab:gray"))):
            vals = [kinds[kind][c] for c in contexts]
            finite = [v for v in vals if v is not None]
            vals.append(float(np.mean(finite)) if finite else None)
            ax.bar(x + offset, [np.nan if v is None else v for v in vals], width=0.4, color=color,
                   label="variable impedance (learned)" if kind == "learned" else "fixed impedance (hand-tuned)")
        ax.set_xticks(x, [f"mu={float(c):.1f}" for c in contexts] + ["mean"], fontsize=8)
        ax.set_ylabel("time to seat (s)")
        ax.set_title(task)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)
