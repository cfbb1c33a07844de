"""The originals check: ``--variant auto``'s build of a variant whose model is not whole,
weighed against the originals (or, when the tournament chose the originals, its runner-up).

The better of the two (:func:`measurements.beats_originals`) is kept in place, the other in
``checked/<name>/``. With ``--repair auto`` the first repairs (:data:`repair.FIRST`: merge,
bridge, global) are tried on each build before the other is built or any later repair
runs: the later repairs go to the better of the two, continuing its models, and to the other
only when that one stays broken.
"""

from __future__ import annotations

import logging
from typing import Sequence

from ..core import atomic
from ..core.errors import NoBaselineError, NoOneSceneError, TooFewMatchesError
from ..core.executor import Executor
from ..core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from ..core.workspace import Workspace
from ..model.report import save_report
from . import measurements
from .reconstruct import ReconstructResult, build_model

log = logging.getLogger(__name__)

Built = ReconstructResult | TooFewMatchesError

#: Failures of the frames' geometry, not their contrast, and why other features of the same
#: frames would fail the same way: the other is not built to check.
SAME_FOR_ANY_FEATURES: dict[type[TooFewMatchesError], str] = {
    NoBaselineError: "frames that only turn or stand still hold no depth, whatever features "
                     "are found on them",
    NoOneSceneError: "other features of the same frames follow the same motion",
}


class OriginalsCheck:
    """Builds ``variant``, and ``other`` beside it when the variant's model is not whole."""

    def __init__(self, ws: Workspace, variant: str, other: str, opts: ReconstructOptions, *,
                 enhance_opts: EnhanceOptions, feature_opts: FeatureOptions | None,
                 candidates: Sequence[str], notes: Sequence[str], on_error: str,
                 executor: Executor, verbose: bool, evidence: bool = True) -> None:
        self.ws, self.variant, self.other, self.opts = ws, variant, other, opts
        self.evidence = evidence
        self.common = dict(enhance_opts=enhance_opts, feature_opts=feature_opts,
                           on_error=on_error, executor=executor, verbose=verbose)
        self.variant_only = dict(candidates=candidates, notes=notes)
        self.built: dict[str, Built] = {}
        # A rerun may find the other's build in place (it was kept, or a kill left it there).
        here = atomic.read_json(ws.models().state_file).get("features", {}).get("variant")
        self.in_place = other if here == other else variant

    def run(self) -> ReconstructResult:
        staged = self.opts.repair == "auto"
        variant, other = self.variant, self.other
        if _whole(self.build(variant, defer=staged)):
            return self.built[variant]
        failed = self.built[variant]
        why = SAME_FOR_ANY_FEATURES.get(type(failed))
        if why:
            raise type(failed)(f"{failed}; {variant_in_words(other)} not built to check: "
                               f"{why}") from None
        if not self.evidence and not isinstance(failed, ReconstructResult):
            # Every candidate was measured already (the race found no pair that links under
            # any) and this one made no model: another build would only say so again, slower.
            raise TooFewMatchesError(f"{failed}; {variant_in_words(other)} not built to "
                                     "check: the race found no pair that any candidate "
                                     "links") from None
        log.info("'%s' gave %s: building %s to check", variant, describe_build(failed),
                 variant_in_words(other))
        self.build(other, defer=staged)
        if staged:  # the better first; the other only if that one stays broken
            for name in self.ranked():
                if _whole(self.built[name]):
                    break
                if self.waiting(name) and _whole(self.build(name, defer=False)):
                    break
        return self.keep()

    def build(self, name: str, defer: bool) -> Built:
        """Build ``name`` in place (resuming its earlier build, if any)."""
        self.put_in_place(name)
        try:
            self.built[name] = build_model(
                self.ws, name, self.opts, defer_later_repairs=defer, **self.common,
                **(self.variant_only if name == self.variant else {}))
        except TooFewMatchesError as failed:
            self.built[name] = failed
        return self.built[name]

    def rank(self, name: str) -> tuple[int, int]:
        """Registered images, then points; a build that failed ranks last."""
        built = self.built.get(name)
        if not isinstance(built, ReconstructResult):
            return (-1, -1)
        return (built.report.registered_images, built.report.points3D)

    def ranked(self) -> tuple[str, str]:
        """The two builds, the one that would be kept now first."""
        orig, var = ("original", self.other) if self.variant == "original" else \
            (self.other, self.variant)
        if measurements.beats_originals(self.rank(var), self.rank(orig),
                                        self.opts.originals_margin):
            return var, orig
        return orig, var

    def waiting(self, name: str) -> bool:
        """Whether a later repair (or, for a failed build, any) is still to try."""
        built = self.built[name]
        return not isinstance(built, ReconstructResult) or bool(built.report.repairs_waiting)

    def keep(self) -> ReconstructResult:
        """Put the better build in place and say in its report what was weighed."""
        variant, other = self.variant, self.other
        first, second = self.built[variant], self.built[other]
        best, loser = self.ranked()
        if self.rank(best) == (-1, -1):
            raise TooFewMatchesError(f"{first}; {variant_in_words(other)}, built to check, "
                                     f"gave no usable model either: {second}") from None
        self.put_in_place(best)
        where = "the originals are" if loser == "original" else f"'{loser}' is"
        near = f"; '{loser}' has at most {self.opts.originals_margin * 100:g}% more points, " \
            "a near tie" if self.rank(best) < self.rank(loser) else ""
        sentence = (f"Features from '{variant}' gave {describe_build(first)}; "
                    f"{variant_in_words(other)}, built to check, gave "
                    f"{describe_build(second)}: kept {variant_in_words(best)} ({where} in "
                    f"checked/){near}.")
        log.warning("%s", sentence)
        kept = self.built[best]
        kept.report = save_report(self.ws.models(), "checked", {"checked": sentence})
        return kept

    def put_in_place(self, name: str) -> None:
        """Move the build in place to ``checked/<its name>/`` and ``name``'s, if any, in."""
        if self.in_place != name:
            self.ws.models().move_to(self.ws.checked_models(self.in_place))
            if self.ws.checked_models(name).exists():
                self.ws.checked_models(name).move_to(self.ws.models())
            self.in_place = name


def variant_in_words(variant: str) -> str:
    return "the originals" if variant == "original" else f"'{variant}'"


def describe_build(built: Built) -> str:
    """What a build gave, in words."""
    if not isinstance(built, ReconstructResult):
        return f"no usable model ({built})"
    r = built.report
    waiting = f" (repairs not tried: {', '.join(r.repairs_waiting)})" \
        if r.repairs_waiting else ""
    return (f"{r.registered_images}/{r.images} images in {len(r.models)} model(s) with "
            f"{r.points3D} points{waiting}")


def _whole(built: Built) -> bool:
    return isinstance(built, ReconstructResult) and built.report.whole
