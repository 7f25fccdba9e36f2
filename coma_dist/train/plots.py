"""curves.png: test win rate and return against env steps, from metrics.jsonl records."""

from __future__ import annotations

from pathlib import Path


def plot_curves(records: list[dict], path: Path, title: str) -> bool:
    """Draw the evaluation curves; returns False (and draws nothing) without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    evals = [r for r in records if r.get("kind") == "eval"]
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
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True
