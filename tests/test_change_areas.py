"""``change``'s areas on a hand-made height difference with known volumes: a coral head
wholly inside the ground both surveys cover is measured whole; one that runs past the edge of
that ground is marked ``at_edge``, its volume the part compared."""

from __future__ import annotations

import numpy as np

from cmapsfm.core.options import ChangeOptions
from cmapsfm.survey.change import _locate, _measure
from cmapsfm.survey.ortho import Grid

CELL = 0.01  # metres


def _head(shape: tuple[int, int], row: float, col: float, height: float, radius: float
          ) -> np.ndarray:
    """A smooth mound: ``height`` metres at (row, col), falling to nothing ``radius`` cells
    out (a raised cosine)."""
    rows, cols = np.indices(shape)
    r = np.hypot(rows - row, cols - col) / radius
    return np.where(r < 1, height * 0.5 * (1 + np.cos(np.pi * r)), 0.0)


def test_a_change_past_the_compared_ground_is_at_its_edge_and_one_inside_is_whole():
    shape = (200, 300)
    rng = np.random.default_rng(4)
    both = np.zeros(shape, bool)
    both[:, :200] = True  # the second survey covers the left two thirds of the first's
    inner = _head(shape, 100, 80, 0.05, 25)
    edge = _head(shape, 100, 195, 0.05, 25)
    truth = inner + edge
    difference = np.where(both, truth + rng.normal(0, 0.001, shape), np.nan)
    measured = _measure(difference, both, CELL, ChangeOptions())
    regions = _locate(measured["areas"], measured["at_edge"], difference,
                      Grid((0.0, 2.0), CELL, shape[1], shape[0]))
    assert [r["kind"] for r in regions] == ["gained", "gained"]
    whole, edge_one = sorted(regions, key=lambda r: r["plan_xy"][0])
    assert not whole["at_edge"] and edge_one["at_edge"]
    assert abs(whole["volume"] / (inner.sum() * CELL ** 2) - 1) < 0.1  # the target
    # the one at the edge: less than its part on the compared ground (changes are looked for
    # EDGE_CELLS inside it)
    assert 0.25 * edge[both].sum() < edge_one["volume"] / CELL ** 2 < edge[both].sum()
