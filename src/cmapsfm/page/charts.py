"""The page's charts and cloud views, drawn with matplotlib (Agg) into PNG bytes.

Clouds are subsampled for drawing only (``max_points``); every count shown comes from the
caller. ``cmapsfm`` imports zlib before pycolmap, so writing PNGs here is safe (see the
package docstring).
"""

from __future__ import annotations

import io

import numpy as np

from ..model.frame import Frame

#: One colour per model (largest first), then gray for the rest.
MODEL_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_of(fig, dpi: int = 100) -> bytes:
    """``fig`` as PNG bytes; the figure is closed."""
    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def model_colour(k: int) -> str:
    return MODEL_COLOURS[k] if k < len(MODEL_COLOURS) else "#7f7f7f"


def link_bars(order: list[str], inliers: list[int], model_of: dict[str, int],
              weakest: list[tuple[str, str]]) -> bytes:
    """Verified inliers between consecutive images along ``order`` (log scale): bars coloured
    by the model holding both ends, a red mark where the model breaks (the ends are in
    different models, or one is unregistered), the weakest links named.

    ``inliers[i]`` is the count between ``order[i]`` and ``order[i + 1]``.
    """
    if len(inliers) != len(order) - 1:
        raise ValueError(f"{len(order)} images need {len(order) - 1} links, got {len(inliers)}")
    plt = _plt()
    n = len(inliers)
    fig, ax = plt.subplots(figsize=(min(14, 4 + 0.16 * n), 3.6))
    xs = np.arange(n)
    heights = np.maximum(np.asarray(inliers, float), 0.8)  # a missing pair still shows
    colours, breaks = [], []
    for i, (a, b) in enumerate(zip(order, order[1:])):
        ma, mb = model_of.get(a), model_of.get(b)
        if ma is not None and ma == mb:
            colours.append(model_colour(ma))
        else:
            colours.append("#bbbbbb")
            breaks.append(i)
    ax.set_axisbelow(True)
    ax.bar(xs, heights, color=colours, width=0.85)
    ax.set_yscale("log")
    ax.set_ylim(0.7, max(heights.max() * 3, 10))
    for i in breaks:
        ax.axvline(i, color="#a4161a", lw=1.4, ls="--", zorder=0)
    names = {pair: k for k, pair in enumerate(zip(order, order[1:]))}
    for a, b in weakest:
        i = names.get((a, b), names.get((b, a)))
        if i is not None:
            ax.annotate(f"{inliers[i]}", (i, heights[i]), xytext=(0, 4),
                        textcoords="offset points", ha="center", fontsize=8, color="#a4161a")
    ax.set_xlim(-0.8, n - 0.2)
    ax.set_xlabel("link i: image i and image i+1 in capture order"
                  + ("  (dashed red: the model breaks here)" if breaks else ""))
    ax.set_ylabel("verified inliers (log)")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return png_of(fig)


def pair_matrix(order: list[str], links: dict[tuple[str, str], int]) -> bytes:
    """The verified inliers of every pair as a heat map (log colour scale), in capture order."""
    from matplotlib.colors import LogNorm

    plt = _plt()
    index = {name: i for i, name in enumerate(order)}
    m = np.full((len(order), len(order)), np.nan)
    for (a, b), count in links.items():
        if a in index and b in index and count > 0:
            m[index[a], index[b]] = m[index[b], index[a]] = count
    fig, ax = plt.subplots(figsize=(5.4, 4.6))
    finite = m[np.isfinite(m)]
    norm = LogNorm(vmin=max(1, finite.min()), vmax=max(2, finite.max())) if finite.size \
        else None
    im = ax.imshow(m, cmap="viridis", norm=norm, interpolation="nearest")
    fig.colorbar(im, ax=ax, label="verified inliers (log)")
    ax.set_xlabel("image (capture order)")
    ax.set_ylabel("image (capture order)")
    ax.set_title("every verified pair; blank: no verified geometry", fontsize=10)
    fig.tight_layout()
    return png_of(fig)


def subsample(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    """Indices of at most ``max_points`` of ``n`` items, spread at random (fixed seed)."""
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, max_points, replace=False))


def _limits(values: np.ndarray, extra: np.ndarray) -> tuple[float, float]:
    """The 1st-99th percentile range of ``values`` (stray points do not shrink the view),
    widened to hold ``extra`` (the cameras)."""
    lo, hi = np.percentile(values, [1, 99]) if len(values) else (0.0, 1.0)
    if len(extra):
        lo, hi = min(lo, extra.min()), max(hi, extra.max())
    pad = 0.05 * (hi - lo or 1.0)
    return lo - pad, hi + pad


def cloud_views(points: np.ndarray, colours: np.ndarray, frame: Frame, *,
                cameras: list[tuple[np.ndarray, np.ndarray, int]] = (),
                max_points: int = 150_000, title: str = "") -> bytes:
    """Orthographic views from above and from the side: points in their colours, cameras as
    arrows along their viewing direction in their model's colour.

    Parameters
    ----------
    points : ndarray, shape (N, 3), float
    colours : ndarray, shape (N, 3), uint8 RGB
    cameras : (centre (3,), viewing direction (3,), model index) per registered image
    """
    plt = _plt()
    keep = subsample(len(points), max_points)
    p, c = np.asarray(points, float)[keep], np.asarray(colours)[keep] / 255.0
    centres = np.array([cam[0] for cam in cameras]).reshape(-1, 3)
    dirs = np.array([cam[1] for cam in cameras]).reshape(-1, 3)
    models = [cam[2] for cam in cameras]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.6))
    span = np.ptp(np.vstack([p, centres]) if len(p) else centres, axis=0).max() \
        if len(p) or len(centres) else 1.0
    arrow = 0.04 * (span or 1.0)
    for ax, (h, v, label) in zip(axes, ((frame.right, frame.forward, "from above"),
                                        (frame.right, frame.up, "from the side"))):
        ph, pv = p @ h, p @ v
        ch, cv = centres @ h, centres @ v
        size = float(np.clip(40_000 / max(len(p), 1), 0.4, 6.0))
        ax.scatter(ph, pv, c=c, s=size, marker="o", linewidths=0, rasterized=True)
        if len(centres):
            ax.quiver(ch, cv, dirs @ h, dirs @ v, color=[model_colour(m) for m in models],
                      angles="xy", scale_units="xy", scale=1 / arrow, width=0.004,
                      headwidth=3, headlength=3.5, zorder=3)
            ax.scatter(ch, cv, s=9, c=[model_colour(m) for m in models], zorder=4)
        ax.set_xlim(*_limits(ph, ch))
        ax.set_ylim(*_limits(pv, cv))
        ax.set_aspect("equal")
        ax.set_title(label, fontsize=11)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_facecolor("#fbfbfb")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return png_of(fig)


def cost_bars(stages: dict[str, dict]) -> bytes:
    """Wall time, CPU time and peak memory per stage, side by side."""
    plt = _plt()
    names = list(stages)
    fig, axes = plt.subplots(1, 3, figsize=(13, 0.9 + 0.34 * len(names)), sharey=True)
    ys = np.arange(len(names))
    for ax, (key, label, colour) in zip(axes, (("seconds", "wall time (s)", "#1f77b4"),
                                               ("cpu_seconds", "CPU time (s)", "#ff7f0e"),
                                               ("peak_memory_mb", "peak memory (MB)",
                                                "#2ca02c"))):
        raw = [stages[n].get(key) for n in names]
        values = [float(v or 0) for v in raw]
        ax.barh(ys, values, color=colour)
        for y, value, known in zip(ys, values, raw):
            ax.text(value, y, f" {value:,.1f}" if known is not None else " not measured",
                    va="center", fontsize=8)
        ax.set_xlabel(label)
        ax.set_xlim(0, max(values + [1e-9]) * 1.25)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(ys, names, fontsize=9)
    axes[0].invert_yaxis()
    fig.tight_layout()
    return png_of(fig)
