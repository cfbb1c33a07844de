"""What each step of a stage was made from, so a rerun redoes exactly what changed.

A stage's steps run in order (``reconstruct``: features, matching, mapping; ``dense``:
undistort, depth, fusion, mesh). Each finished step records its *recipe* (the inputs and
options its output depends on) in one JSON file, written atomically. A rerun skips a step whose
recipe is unchanged; a step whose recipe changed is redone, and every later step with it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from . import atomic


class StageState:
    """The recipes of one stage's finished steps (and a few notes beside them)."""

    def __init__(self, path: Path, steps: Sequence[str], data: dict[str, Any]) -> None:
        self.path = path
        self.steps = list(steps)
        self.data = data

    @classmethod
    def load(cls, path: Path, steps: Sequence[str], *, valid: bool = True) -> "StageState":
        """The recorded state, or an empty one when ``valid`` is false (its outputs are gone)."""
        return cls(path, steps, atomic.read_json(path) if valid else {})

    def current(self, step: str, recipe: Any) -> bool:
        """Whether ``step`` finished with this ``recipe``."""
        return step in self.data and self.data[step] == recipe

    def record(self, step: str, recipe: Any) -> None:
        """``step`` finished with ``recipe``; a changed recipe forgets the later steps."""
        if self.data.get(step) != recipe:
            self._forget_after(step)
        self.data[step] = recipe
        self._write()

    def invalidate(self, step: str) -> None:
        """``step`` and the steps after it must be redone."""
        self.data.pop(step, None)
        self._forget_after(step)
        self._write()

    def clear(self) -> None:
        """Every step must be redone (notes are dropped too)."""
        self.data = {}
        self._write()

    def note(self, key: str, value: Any) -> None:
        """Keep ``value`` beside the recipes (e.g. what a repair tried)."""
        self.data[key] = value
        self._write()

    def spend(self, costs: dict[str, dict]) -> dict[str, dict]:
        """Add this call's ``{step: {"seconds", "cpu_seconds", "peak_memory_mb"}}`` to what
        earlier calls spent on the same work (a resumed or continued step costs every call's
        share); returns the totals. :meth:`clear` and :meth:`forget_spent` start them over."""
        spent = self.data.setdefault("spent", {})
        for step, cost in costs.items():
            old = spent.get(step)
            spent[step] = dict(cost) if old is None else {
                "seconds": round(old["seconds"] + cost["seconds"], 3),
                "cpu_seconds": round((old["cpu_seconds"] or 0) + (cost["cpu_seconds"] or 0), 3),
                "peak_memory_mb": max(old["peak_memory_mb"] or 0, cost["peak_memory_mb"] or 0)}
        self._write()
        return {step: dict(cost) for step, cost in spent.items()}

    def forget_spent(self, *steps: str) -> None:
        """The work of ``steps`` starts over: what earlier calls spent on it no longer counts."""
        for step in steps:
            self.data.get("spent", {}).pop(step, None)
        self._write()

    def get(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def _forget_after(self, step: str) -> None:
        for later in self.steps[self.steps.index(step) + 1:]:
            self.data.pop(later, None)

    def _write(self) -> None:
        atomic.write_json(self.path, self.data)
