"""Connected parts of a graph drawn on image names: the match graph's, wherever a wing needs
them (the reconstruction's view graph, the selection's evidence check)."""

from __future__ import annotations

from typing import Iterable


class Forest:
    """Union-find over image names."""

    def __init__(self, names: list[str]) -> None:
        self.parent = {n: n for n in names}

    def find(self, n: str) -> str:
        while self.parent[n] != n:
            self.parent[n] = self.parent[self.parent[n]]
            n = self.parent[n]
        return n

    def join(self, a: str, b: str) -> bool:
        """Join the parts of ``a`` and ``b``; whether they were apart."""
        ra, rb = self.find(a), self.find(b)
        self.parent[ra] = rb
        return ra != rb


def parts(names: list[str], links: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The connected parts of the graph ``links`` (name pairs, or a dict keyed by them) draws
    on ``names`` (a link between names not in ``names`` is ignored), largest first, each in
    ``names``' order."""
    forest = Forest(names)
    for a, b in links:
        if a in forest.parent and b in forest.parent:
            forest.join(a, b)
    out: dict[str, list[str]] = {}
    for n in names:
        out.setdefault(forest.find(n), []).append(n)
    return sorted(out.values(), key=len, reverse=True)


def component_sizes(names: list[str], links: Iterable[tuple[str, str]]) -> list[int]:
    """The images in each connected part of the match graph, largest first."""
    return [len(part) for part in parts(names, links)]
