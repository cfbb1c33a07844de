"""``tournament.png``: running totals round by round, and the final ranking, at a glance."""

from __future__ import annotations

from pathlib import Path

from ..core import atomic
from .tournament import Tournament

_BASELINES = {"original": "#000000", "enhanced": "#6b6b6b"}


def draw_tournament(tournaments: list[Tournament], ranking: list[dict], path: Path) -> Path:
    """Draw the first tournament's running totals (left) and the overall ranking (right).

    The four best colormaps are coloured, ``original`` and ``enhanced`` are dashed black and
    dark gray so "no colormap" is always easy to find, the others are thin light-gray lines.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = tournaments[0]
    top = [r["name"] for r in ranking if r["name"] not in _BASELINES][:4]
    palette = dict(zip(top, ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e")))
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 6.5), width_ratios=(1.6, 1))
    # Totals grow every round; shown against the round's leader they stay readable.
    leader = {r.index: max(max(r.totals.values()), 1) for r in first.rounds}
    for c in first.candidates:
        xs = [r.index for r in first.rounds if c in r.totals]
        ys = [100.0 * r.totals[c] / leader[r.index] for r in first.rounds if c in r.totals]
        if c in palette:
            left.plot(xs, ys, color=palette[c], lw=2.2, label=c, zorder=3)
        elif c in _BASELINES:
            left.plot(xs, ys, color=_BASELINES[c], lw=1.8, ls="--", label=c, zorder=2)
        else:
            left.plot(xs, ys, color="#c7c7c7", lw=0.9, zorder=1)
        if xs:
            left.plot(xs[-1], ys[-1], "o", ms=3, color=palette.get(c, _BASELINES.get(c, "#a0a0a0")))
    what = {"inliers": "verified inliers", "matches": "ratio-test matches",
            "log-inliers": "log(1 + inliers)", "weakest": "10th-percentile inliers"}[first.score]
    left.set_xlabel("round")
    left.set_ylabel(f"{what}, % of the round's leader")
    left.set_title(f"tournament (seed {first.seed}): each line ends where it was dropped")
    left.legend(loc="upper left", fontsize=8, frameon=False)
    left.grid(alpha=0.3)

    names = [r["name"] for r in ranking][::-1]
    scores = [r["score"] for r in ranking][::-1]
    colours = [palette.get(n, _BASELINES.get(n, "#c7c7c7")) for n in names]
    right.barh(names, scores, color=colours)
    right.tick_params(axis="y", labelsize=8)
    if len(tournaments) == 1:
        right.set_xlabel(f"total {what} (eliminated: at elimination)")
        right.set_title("final ranking")
    else:
        right.set_xlabel(f"first places in {len(tournaments)} tournaments")
        right.set_title("ranking over repeats")
    fig.tight_layout()
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
