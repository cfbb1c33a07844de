"""``compare``: the same reconstruction per variant, one row each — the paper's Tables 2-3.

Each variant gets its own database and models under ``compare/<variant>/`` (resumable like
``reconstruct``). The table is written as Markdown, CSV and JSON in ``reports/``; its first line
says plainly whether any variant beat the original images.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from .core import atomic, progress
from .core.errors import TooFewMatchesError
from .core.executor import Executor, using
from .core.options import (
    CompareOptions,
    EnhanceOptions,
    FeatureOptions,
    PipelineOptions,
    ReconstructOptions,
    SelectOptions,
)
from .core.workspace import Workspace
from .image.variants import PER_IMAGE
from .model.groundtruth import accuracy, load_ground_truth
from .model.sparse import read_models
from .page import compare_page
from .pipeline import expand_variants
from .sfm.measurements import beats_originals
from .sfm.reconstruct import build_model
from .survey.accuracy import survey_accuracy

log = logging.getLogger(__name__)

COLUMNS = ("variant", "min_features", "images", "features_per_image", "verified_pairs",
           "inlier_matches", "weakest_link", "weakest_consecutive_link", "p10_consecutive_link",
           "models", "registered_images", "points3D", "mean_track_length",
           "mean_reprojection_error", "seconds")
GT_COLUMNS = ("centre_error_median", "centre_error_max", "centre_error_median_fraction",
              "rotation_error_median_deg")


@dataclass
class CompareResult:
    rows: list[dict]
    verdict: str
    markdown_path: Path
    csv_path: Path
    seconds: float
    deliverables: dict = field(default_factory=dict)

    @property
    def failures(self) -> dict[str, str]:
        """Images left out with ``on_error="skip"`` (by any variant)."""
        return {k: v for row in self.rows for k, v in row.get("unreadable", {}).items()}

    def summary(self) -> dict:
        return {"verdict": self.verdict, "rows": self.rows, "seconds": round(self.seconds, 3),
                **({"deliverables": self.deliverables} if self.deliverables else {})}


@progress.logged("compare")
def compare(ws: Workspace, opts: CompareOptions | None = None, *,
            stages: PipelineOptions | None = None, executor: Executor | None = None,
            verbose: bool = False) -> CompareResult:
    """Reconstruct every variant of ``opts.variants`` (at every density of
    ``opts.densities``) with the same options; write ``reports/compare.{md,csv,json}`` and
    ``compare.html``.

    Parameters
    ----------
    ws : Workspace
        The images; each variant's build goes to ``compare/<variant>/``.
    opts : CompareOptions, optional
        The variants, densities and ground truth.
    stages : PipelineOptions, optional
        The ``reconstruct``, ``enhance``, ``features``, ``select`` (for ``topN``), ``report``
        and ``input`` options every variant is built with.
    executor : Executor, optional
        One pool for all variants; a local one of one worker per core by default.
    verbose : bool
        COLMAP's log to stderr instead of ``logs/colmap.log``.
    """
    opts = opts or CompareOptions()
    stages = stages or PipelineOptions()
    reconstruct_opts, enhance_opts, feature_opts = \
        stages.reconstruct, stages.enhance, stages.features
    select_opts, on_error = stages.select, stages.input.on_error
    densities = [int(v) for v in opts.densities.split(",") if v.strip()]
    start = time.perf_counter()
    truth = load_ground_truth(opts.gt) if opts.gt else None
    ws.save_options("compare", opts)
    with using(executor) as pool:
        variants = expand_variants(ws, opts.variants, select_opts=select_opts,
                                   enhance_opts=enhance_opts, feature_opts=feature_opts,
                                   executor=pool)
        settings = [(v, replace(feature_opts, min_features=d), f"{v}@{d}")
                    for v in variants for d in densities] or \
            [(v, feature_opts, v) for v in variants]
        rows = [_compare_one(ws, variant, label, reconstruct_opts, enhance_opts, density, truth,
                             verbose, pool, select_opts, on_error)
                for variant, density, label in settings]
    verdict = best_variant_sentence(rows, reconstruct_opts.originals_margin)
    columns = list(COLUMNS) + (list(GT_COLUMNS) if truth is not None else [])
    deliverables = survey_accuracy(ws, Path(opts.gt)) if opts.gt else {}
    atomic.write_text(ws.compare_md, verdict + "\n\n" + _markdown(rows, columns)
                      + _deliverables_markdown(deliverables))
    atomic.write_text(ws.compare_csv, _csv(rows, columns))
    seconds = time.perf_counter() - start
    atomic.write_text(ws.compare_json, json.dumps(
        {"verdict": verdict, "rows": rows, "ground_truth": opts.gt or None,
         "deliverables": deliverables or None, "seconds": round(seconds, 3)}, indent=1)
        + "\n")
    compare_page(ws, rows, verdict, stages.report)
    if all("failed" in row for row in rows):
        raise TooFewMatchesError("no variant could be reconstructed:\n" + "\n".join(
            f"  {row['variant']}: {row['failed']}" for row in rows), ws.source)
    return CompareResult(rows=rows, verdict=verdict, markdown_path=ws.compare_md,
                         csv_path=ws.compare_csv, seconds=seconds, deliverables=deliverables)


def _deliverables_markdown(scores: dict) -> str:
    """The main build's cloud, height map and orthomosaic against a simulation's truth."""
    if not scores:
        return ""
    lines = [f"\nDeliverables of the main build against the simulation's truth (1 GSD = "
             f"{scores['gsd_m'] * 1000:.2f} mm, after the similarity onto the true cameras):\n"]
    cloud, height, plan = (scores.get(k) for k in ("cloud", "height", "ortho"))
    if cloud:
        lines.append(f"- dense cloud ({cloud['points']:,} points): accuracy "
                     f"{cloud['accuracy_2gsd']:.1%} / {cloud['accuracy_5gsd']:.1%} and "
                     f"completeness {cloud['completeness_2gsd']:.1%} / "
                     f"{cloud['completeness_5gsd']:.1%} at 2 / 5 GSD")
    if height and height["rmse_gsd"] is not None:
        lines.append(f"- height map: RMSE {height['rmse_gsd']:.2f} GSD, median "
                     f"{height['median_gsd']:+.2f} GSD, over {height['coverage']:.1%} of "
                     "the plot")
    if plan and plan["median_shift_gsd"] is not None:
        lines.append(f"- orthomosaic: geolocation {plan['median_shift_gsd']:.2f} GSD "
                     f"(median over {plan['tiles']} tiles, at most "
                     f"{plan['max_shift_gsd']:.2f})")
    if len(lines) == 1:
        lines.append("- no dense cloud or site plan yet: run 'cmapsfm dense' and "
                     "'cmapsfm ortho'")
    return "\n".join(lines) + "\n"


def _compare_one(ws: Workspace, variant: str, label: str, opts: ReconstructOptions,
                 enhance_opts: EnhanceOptions, density: FeatureOptions, truth, verbose: bool,
                 executor: Executor, select_opts: SelectOptions | None, on_error: str) -> dict:
    """One table row: ``variant``'s model at ``density`` built and measured (or why it
    failed), in ``compare/<label>/``."""
    paths = ws.models(label)
    log.info("compare: reconstructing with features from '%s'", label)
    candidates = []
    if variant == PER_IMAGE:
        candidates = expand_variants(ws, opts.per_image_candidates, select_opts=select_opts,
                                     enhance_opts=enhance_opts, feature_opts=density,
                                     executor=executor, per_image=False)
    try:
        report = build_model(ws, variant, opts, enhance_opts=enhance_opts,
                             feature_opts=density, paths=paths, candidates=candidates,
                             on_error=on_error, executor=executor, verbose=verbose).report
        values = report.to_dict()
        row = {k: values[k] for k in COLUMNS if k in values}
        row["models"] = len(report.models)
        row["variant"] = label
        row["min_features"] = density.min_features
        if report.unreadable:
            row["unreadable"] = report.unreadable
    except TooFewMatchesError as err:
        log.warning("%s", err)
        row = {"variant": label, "min_features": density.min_features, "registered_images": 0,
               "points3D": 0, "models": 0, "failed": str(err)}
    if truth is not None and row.get("models"):
        row.update(accuracy(read_models(paths)[0], truth))
    return row


def _key(row: dict) -> tuple:
    return (row.get("registered_images", 0), row.get("points3D", 0))


def best_variant_sentence(rows: list[dict], margin: float) -> str:
    """The table's first line: which variant did best, and whether it beat the originals by
    the rule ``--variant auto`` keeps (:func:`~cmapsfm.sfm.measurements.beats_originals`)."""
    originals = [r for r in rows if r["variant"].split("@")[0] == "original"]
    others = [r for r in rows if r not in originals]
    if not originals:
        best = max(rows, key=_key)
        return (f"Best: '{best['variant']}' ({best.get('registered_images', 0)} registered "
                f"images, {best.get('points3D', 0)} points); 'original' was not compared.")
    original = max(originals, key=_key)
    named = f" ('{original['variant']}')" if "@" in original["variant"] else ""
    rival = max(others, key=_key) if others else None
    if rival is None or not beats_originals(_key(rival), _key(original), margin):
        near = f" ('{rival['variant']}' has at most {margin * 100:g}% more points, a near tie)" \
            if rival is not None and _key(rival) > _key(original) else ""
        return (f"The original images{named} do best here: "
                f"{original.get('registered_images', 0)} registered images and "
                f"{original.get('points3D', 0)} points; no variant beat them{near}.")
    return (f"'{rival['variant']}' beats the original images{named}: "
            f"{rival['registered_images']} registered images and {rival['points3D']} points "
            f"against {original.get('registered_images', 0)} and "
            f"{original.get('points3D', 0)}.")


def _markdown(rows: list[dict], columns: list[str]) -> str:
    lines = ["| " + " | ".join(c.replace("_", " ") for c in columns) + " |",
             "|" + "|".join("---" if c == "variant" else "---:" for c in columns) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(str(row.get(c, "—")) for c in columns) + " |")
    failed = [r for r in rows if "failed" in r]
    lines += [f"\n{r['variant']}: {r['failed']}" for r in failed]
    return "\n".join(lines) + "\n"


def _csv(rows: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()
