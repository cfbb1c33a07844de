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
from dataclasses import dataclass
from pathlib import Path

from . import atomic
from .errors import OptionsError, TooFewMatchesError
from .executor import Executor, using
from .features import check_variant
from .mapping import read_models
from .options import EnhanceOptions, ReconstructOptions, SelectOptions
from .reconstruct import build_model
from .workspace import Workspace

log = logging.getLogger(__name__)

COLUMNS = ("variant", "images", "features_per_image", "verified_pairs", "inlier_matches",
           "weakest_link", "weakest_consecutive_link", "p10_consecutive_link",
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

    def summary(self) -> dict:
        return {"verdict": self.verdict, "rows": self.rows, "seconds": round(self.seconds, 3)}


def expand_variants(ws: Workspace, spec: str, select_opts: SelectOptions | None,
                    enhance_opts: EnhanceOptions, executor: Executor | None = None,
                    per_image: bool = True) -> list[str]:
    """``original,enhanced,top3,jet`` -> variant names; ``topN`` is the selection's best N
    colormaps (running select-colormap first if needed)."""
    out: list[str] = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        if item.startswith("top") and item[3:].isdigit():
            from .selection import NO_COLORMAP, read_ranking, select_colormap

            ranking = read_ranking(ws)
            if ranking is None:
                select_colormap(ws, select_opts, enhance_opts, executor)
                ranking = read_ranking(ws)
            maps = [r["name"] for r in ranking if r["name"] not in NO_COLORMAP]
            out += maps[: int(item[3:])]
        else:
            out.append(check_variant(item, per_image))
    if not out:
        raise OptionsError(f"no variants to compare in {spec!r}")
    return list(dict.fromkeys(out))


def compare(ws: Workspace, variants: list[str], opts: ReconstructOptions | None = None,
            enhance_opts: EnhanceOptions | None = None, gt: Path | None = None, *,
            verbose: bool = False, executor: Executor | None = None,
            select_opts: SelectOptions | None = None) -> CompareResult:
    """Reconstruct every variant with the same options; write ``reports/compare.{md,csv,json}``.

    Per-image and per-pair work runs on ``executor`` (one local pool for all variants by
    default)."""
    from .groundtruth import load_ground_truth

    opts = opts or ReconstructOptions()
    enhance_opts = enhance_opts or EnhanceOptions()
    start = time.perf_counter()
    truth = load_ground_truth(gt) if gt else None
    with using(executor, opts.jobs) as pool:
        rows = [_compare_one(ws, variant, opts, enhance_opts, truth, verbose, pool, select_opts)
                for variant in variants]
    verdict = _verdict(rows)
    reports = ws.reports_dir
    md, csv_path = reports / "compare.md", reports / "compare.csv"
    columns = list(COLUMNS) + ([c for c in GT_COLUMNS] if truth is not None else [])
    atomic.write_text(md, verdict + "\n\n" + _markdown(rows, columns))
    atomic.write_text(csv_path, _csv(rows, columns))
    seconds = time.perf_counter() - start
    atomic.write_text(reports / "compare.json", json.dumps(
        {"verdict": verdict, "rows": rows, "ground_truth": str(gt) if gt else None,
         "seconds": round(seconds, 3)}, indent=1) + "\n")
    return CompareResult(rows=rows, verdict=verdict, markdown_path=md, csv_path=csv_path,
                         seconds=seconds)


def _compare_one(ws: Workspace, variant: str, opts: ReconstructOptions,
                 enhance_opts: EnhanceOptions, truth, verbose: bool, executor: Executor,
                 select_opts: SelectOptions | None) -> dict:
    """One table row: ``variant``'s model built and measured (or why it failed)."""
    from .groundtruth import accuracy

    paths = ws.models(variant)
    log.info("compare: reconstructing with features from '%s'", variant)
    try:
        result = build_model(ws, paths, variant, opts, enhance_opts, verbose=verbose,
                             executor=executor, select_opts=select_opts)
        r = result.report
        row = {k: r[k] for k in COLUMNS if k in r}
        row["models"] = len(r["models"])
        row["variant"] = variant
    except TooFewMatchesError as err:
        log.warning("%s", err)
        row = {"variant": variant, "registered_images": 0, "points3D": 0, "models": 0,
               "failed": str(err)}
    if truth is not None and row.get("models"):
        row.update(accuracy(read_models(paths)[0], truth))
    return row


def _key(row: dict) -> tuple:
    return (row.get("registered_images", 0), row.get("points3D", 0))


def _verdict(rows: list[dict]) -> str:
    best = max(rows, key=_key)
    original = next((r for r in rows if r["variant"] == "original"), None)
    if original is None:
        return (f"Best: '{best['variant']}' ({best.get('registered_images', 0)} registered "
                f"images, {best.get('points3D', 0)} points); 'original' was not compared.")
    if _key(original) >= _key(best):
        return (f"The original images do best here: {original['registered_images']} registered "
                f"images and {original['points3D']} points; no variant beat them.")
    return (f"'{best['variant']}' beats the original images: {best['registered_images']} "
            f"registered images and {best['points3D']} points against "
            f"{original['registered_images']} and {original['points3D']}.")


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
