"""The ``reconstruct`` stage: which variant to build, and the build.

An explicit ``--variant`` is built as it is. ``--variant auto`` builds the tournament's winner
(the caller passes it in: this wing knows nothing of tournaments), unless a measurement in this
workspace shows the originals do better; and it never ends below the originals: when the
winner's model is not whole, :class:`OriginalsCheck` builds the originals (or, when the
winner is the originals, the runner-up) beside it and keeps the better.
"""

from __future__ import annotations

import logging
from typing import Sequence

from ..core.errors import OptionsError
from ..core.executor import Executor, using
from ..core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from ..core.workspace import Workspace
from ..image.variants import check_variant
from . import measurements
from .originals_check import OriginalsCheck
from .reconstruct import ReconstructResult, build_model, image_names, recipes

log = logging.getLogger(__name__)


def reconstruct(ws: Workspace, opts: ReconstructOptions | None = None, *,
                winner: str | None = None, runner_up: str | None = None,
                candidates: Sequence[str] = (), evidence: bool = True,
                enhance_opts: EnhanceOptions | None = None,
                feature_opts: FeatureOptions | None = None, on_error: str = "fail",
                executor: Executor | None = None, verbose: bool = False) -> ReconstructResult:
    """``ws.source`` into ``ws.sparse_dir`` with features from ``opts.variant``.

    Parameters
    ----------
    ws : Workspace
        The images and where the model goes.
    opts : ReconstructOptions, optional
        ``opts.variant`` is a variant, or ``auto``.
    winner, runner_up : str, optional
        For ``auto``: the tournament's winner (required) and its best candidate other than
        the originals (built to check when the winner is the originals and falls short).
    candidates : sequence of str
        For ``best-per-image``: the concrete variants each image chooses among.
    evidence : bool
        For ``auto``: whether the tournament found a pair some candidate links. Without it a
        winner that makes no usable model is not checked against another build.
    enhance_opts, feature_opts, on_error, executor, verbose
        As for :func:`~cmapsfm.sfm.reconstruct.build_model`, which builds each variant.

    Returns
    -------
    ReconstructResult
        What was kept; its report says what was checked and why.

    Raises
    ------
    TooFewMatchesError
        Neither the variant nor the build that checked it gave a usable model.
    """
    opts = opts or ReconstructOptions()
    enhance_opts = enhance_opts or EnhanceOptions()
    image_names(ws)  # a folder that cannot be reconstructed fails before any build
    ws.save_options("reconstruct", opts)
    ws.save_options("features", feature_opts or FeatureOptions())
    auto = opts.variant == "auto"
    if auto and winner is None:
        raise OptionsError("--variant auto needs the tournament's winner")
    variant = winner if auto else opts.variant
    common = dict(enhance_opts=enhance_opts, feature_opts=feature_opts, on_error=on_error,
                  verbose=verbose)
    with using(executor) as pool:
        notes: list[str] = []
        better = _originals_do_better(ws, variant, opts, enhance_opts, feature_opts) \
            if auto else None
        if better is not None:
            notes.append(f"{better}; using the originals")
            variant = "original"
        # Checked against, when auto's choice is not whole: the originals, or when the
        # tournament chose them, its runner-up.
        other = None
        if auto:
            other = "original" if variant != "original" else None if notes else runner_up
        variant = check_variant(variant, per_image=True)
        if other is None:
            result = build_model(ws, variant, opts, candidates=candidates, notes=notes,
                                 executor=pool, **common)
        else:
            result = OriginalsCheck(ws, variant, other, opts, candidates=candidates,
                                    notes=notes, executor=pool, evidence=evidence,
                                    **common).run()
        if auto and result.variant == variant != "original" and result.report.checked is None:
            better = _originals_do_better(ws, variant, opts, enhance_opts, feature_opts)
            if better is not None:  # this run measured worse than the originals did
                log.warning("%s; using the originals", better)
                result = build_model(ws, "original", opts,
                                     notes=[f"{better}; using the originals"], executor=pool,
                                     **common)
    return result


def _originals_do_better(ws: Workspace, variant: str, opts: ReconstructOptions,
                         enhance_opts: EnhanceOptions,
                         feature_opts: FeatureOptions | None) -> str | None:
    return measurements.originals_do_better(
        ws, variant, recipes(ws, variant, opts, enhance_opts, feature_opts),
        margin=opts.originals_margin)
