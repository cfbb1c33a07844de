"""``tournament.png``: how each candidate did against the round's best, round by round, and
the ranking against the winner over the rounds both played."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core import atomic
from .tournament import Tournament

_BASELINES = {"original": "#000000", "enhanced": "#6b6b6b"}


def draw_tournament(tournaments: list[Tournament], ranking: list[dict], path: Path) -> Path:
    """Draw the first tournament round by round (left) and the ranking (right).

    Left: each candidate's score on each round's pair as a percentage of the best score on that
    pair, averaged over the rounds it has played, so a line ends where its candidate was dropped
    and totals from different numbers of rounds are never set side by side. Right (one
    tournament): each candidate against the winner over the rounds both played; (repeats):
    first places. The four best colormaps are coloured, ``original`` and ``enhanced`` dashed
    black and dark gray, the others thin light gray; the legend sits outside the data.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = tournaments[0]
    top = [r["name"] for r in ranking if r["name"] not in _BASELINES][:4]
    palette = dict(zip(top, ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e")))
    fig, (left, right) = plt.subplots(1, 2, figsize=(14, 6.5), width_ratios=(1.6, 1))
    for c in first.candidates:
        xs, shares = [], []
        for r in first.rounds:
            if c in r.scores:
                best = max(s.get(first.score) for s in r.scores.values())
                xs.append(r.index)
                shares.append(100.0 * r.scores[c].get(first.score) / max(best, 1))
        ys = np.cumsum(shares) / np.arange(1, len(shares) + 1) if shares else []
        if c in palette:
            left.plot(xs, ys, color=palette[c], lw=2.2, label=c, zorder=3)
        elif c in _BASELINES:
            left.plot(xs, ys, color=_BASELINES[c], lw=1.8, ls="--", label=c, zorder=2)
        else:
            left.plot(xs, ys, color="#c7c7c7", lw=0.9, zorder=1)
        if len(xs):
            left.plot(xs[-1], ys[-1], "o", ms=3, color=palette.get(c, _BASELINES.get(c, "#a0a0a0")))
    what = {"inliers": "verified inliers", "matches": "ratio-test matches",
            "log-inliers": "verified inliers", "weakest": "verified inliers"}[first.score]
    left.set_xlabel("round")
    left.set_ylabel(f"{what} on the round's pair, % of the best (mean so far)")
    left.set_title(f"tournament (seed {first.seed}): each line ends where it was dropped")
    left.legend(loc="upper left", bbox_to_anchor=(0.0, -0.1), ncol=6, fontsize=8,
                frameon=False)
    left.grid(alpha=0.3)

    names = [r["name"] for r in ranking][::-1]
    colours = [palette.get(n, _BASELINES.get(n, "#c7c7c7")) for n in names]
    if len(tournaments) == 1:
        winner = first.winner
        shares, played = [], []
        for n in names:
            own, winners, rounds = first.head_to_head(n, winner)
            shares.append(100.0 * own / max(winners, 1))
            played.append(rounds)
        right.barh(names, shares, color=colours)
        for y, (share, rounds) in enumerate(zip(shares, played)):
            right.text(share, y, f" {share:.0f}% ({rounds})", va="center", fontsize=7)
        right.set_xlim(0, max(shares + [100]) * 1.22)
        right.set_xlabel(f"{what}, % of {winner}'s over the rounds both played (how many)")
        right.set_title("ranking against the winner")
    else:
        right.barh(names, [r["score"] for r in ranking][::-1], color=colours)
        right.set_xlabel(f"first places in {len(tournaments)} tournaments")
        right.set_title("ranking over repeats")
    right.tick_params(axis="y", labelsize=8)
    fig.tight_layout()
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
