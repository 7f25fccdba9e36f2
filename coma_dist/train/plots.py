"""curves.png (test win rate and return) and actions.png (action shares early in training) from metrics.jsonl."""

from __future__ import annotations

from pathlib import Path


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display); matplotlib is a core dependency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(records: list[dict], path: Path, title: str) -> bool:
    """Draw the evaluation curves (test win rate and return) into ``path``."""
    plt = pyplot()
    evals = sorted((r for r in records if r.get("kind") == "eval" and not r.get("final")), key=lambda r: r["t_env"])
    fig, (ax_win, ax_ret) = plt.subplots(1, 2, figsize=(11, 4))
    for mode, style in (("greedy", "-"), ("sampled", "--")):
        pts = [(r["t_env"], r[f"{mode}_win_rate"], r[f"{mode}_return"]) for r in evals if f"{mode}_win_rate" in r]
        if pts:
            steps, wins, rets = zip(*pts, strict=True)
            ax_win.plot(steps, wins, style, marker=".", label=f"test ({mode})")
            ax_ret.plot(steps, rets, style, marker=".", label=f"test ({mode})")
    train = [r for r in records if r.get("kind") == "train"]
    if train:
        ax_ret.plot([r["t_env"] for r in train], [r["train_return"] for r in train], alpha=0.3, label="train")
    ax_win.set(xlabel="env steps", ylabel="win rate", ylim=(-0.02, 1.02), title=f"{title}: test win rate")
    ax_ret.set(xlabel="env steps", ylabel="episode return", title=f"{title}: return")
    for ax in (ax_win, ax_ret):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def plot_action_frequencies(
    records: list[dict], path: Path, title: str, names: list[str], until_t: int = 250_000
) -> bool:
    """Stacked shares of each action per update over the first ``until_t`` env steps (DE-COMA paper, 5.3).

    A policy that has collapsed early shows one band swallowing the others; a diverse one keeps
    several. Returns False when there is nothing to draw.
    """
    rows = [r for r in records if r.get("kind") == "train" and "action_freq" in r and r["t_env"] <= until_t]
    if not rows:
        return False
    plt = pyplot()
    steps = [r["t_env"] for r in rows]
    shares = list(zip(*(r["action_freq"] for r in rows), strict=True))  # [A][updates]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.stackplot(steps, shares, labels=names[: len(shares)], alpha=0.85)
    ax.set(
        xlabel="env steps",
        ylabel="share of agent-steps",
        ylim=(0, 1),
        title=f"{title}: actions taken, first {until_t:,} env steps",
    )
    if steps[-1] > steps[0]:  # one update only: matplotlib warns on an empty x range
        ax.set_xlim(steps[0], steps[-1])
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True
