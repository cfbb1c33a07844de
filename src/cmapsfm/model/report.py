"""What a reconstruction achieved, counted from the database and the models (never estimated):
the :class:`Report` behind ``reports/report.json``, ``report.md`` and ``--json``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.colmap import pycolmap
from ..core.cost import CostMeter
from ..core.workspace import ModelPaths
from ..match.matching import pair_counts
from ..match.viewgraph import describe_breaks, link_health, read_links


@dataclass
class ModelStats:
    """One model: registered images, points, track length, reprojection error."""

    registered_images: int
    points3D: int
    mean_track_length: float
    mean_reprojection_error: float
    mean_observations_per_image: float = 0.0

    @classmethod
    def of(cls, rec) -> "ModelStats":
        return cls(registered_images=rec.num_reg_images(), points3D=rec.num_points3D(),
                   mean_track_length=round(rec.compute_mean_track_length(), 3),
                   mean_reprojection_error=round(rec.compute_mean_reprojection_error(), 4),
                   mean_observations_per_image=round(
                       rec.compute_mean_observations_per_reg_image(), 1))


@dataclass
class Attempt:
    """One repair attempt: where it worked, the numbers before and after, kept or not, why."""

    method: str
    where: list[str]
    before: dict
    after: dict
    kept: bool
    why: str
    seconds: float


@dataclass
class Report:
    """A reconstruction's report. The headline numbers are those of the largest model."""

    variant: str
    images: int
    features: int
    features_per_image: float
    matched_pairs: int
    verified_pairs: int
    inlier_matches: int
    registered_images: int
    points3D: int
    mean_track_length: float
    mean_reprojection_error: float
    models: list[ModelStats]
    warnings: list[str]
    diagnosis: list[str]
    weakest_link: int
    weakest_consecutive_link: int
    p10_consecutive_link: int
    view_graph: dict
    #: What this call spent, per stage (``reconstruct (<variant>): features``, ...).
    stages: dict[str, dict]
    seconds: float
    repair: list[Attempt] = field(default_factory=list)
    #: Repairs of ``--repair`` not tried yet on a model that is not whole (``auto`` tries
    #: the first ones on both variants before the later ones on either).
    repairs_waiting: list[str] = field(default_factory=list)
    per_image: dict[str, list[str]] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    dense_points: int | None = None
    dense: dict | None = None
    #: Images left out because they do not decode (``--on-error skip``), with the reason.
    unreadable: dict[str, str] = field(default_factory=dict)
    #: The SIFT peak threshold each image's features were found with (``--min-features``).
    peak_thresholds: dict[str, float] = field(default_factory=dict)
    #: How the matched pairs were chosen (``--matcher``, and why ``auto`` chose so).
    pairs: str = ""
    #: ``--variant auto``'s check of a broken model against the originals, and what it kept.
    checked: str | None = None
    #: The cameras of the largest model: ``[{"model", "width", "height", "focal_length"}]``.
    cameras: list[dict] = field(default_factory=list)
    #: The tournament behind ``--variant auto``: its winner, verdict and chart, when it ran.
    selection: dict | None = None
    #: What every call spent on this build's stages as they stand (a build resumed, moved to
    #: ``checked/`` and back, or repaired in a later call counts each call's share).
    spent: dict[str, dict] = field(default_factory=dict)

    @property
    def whole(self) -> bool:
        """One model holding every image."""
        return len(self.models) == 1 and self.registered_images == self.images

    def verdict(self, timed: bool = True) -> str:
        """The report's first sentence (``timed``: with the build's time)."""
        if not self.models:
            return f"No model from '{self.variant}' features."
        shape = "one model" if len(self.models) == 1 else f"{len(self.models)} models"
        took = f" in {self.seconds:.0f} s" if timed else ""
        return (f"Features from '{self.variant}': {self.registered_images} of {self.images} "
                f"images registered ({shape}, the largest with {self.points3D:,} points, mean "
                f"track length {self.mean_track_length:.2f}, reprojection error "
                f"{self.mean_reprojection_error:.2f} px){took}.")

    def summary(self) -> dict:
        """The ``--json`` object of ``reconstruct``."""
        return {"images": self.images, "registered_images": self.registered_images,
                "models": [m.registered_images for m in self.models],
                "points3D": self.points3D, "features_per_image": self.features_per_image,
                "inlier_matches": self.inlier_matches, "weakest_link": self.weakest_link,
                "weakest_consecutive_link": self.weakest_consecutive_link,
                "mean_track_length": self.mean_track_length,
                "mean_reprojection_error": self.mean_reprojection_error,
                "seconds": self.seconds}

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        return {k: v for k, v in out.items() if v is not None}

    @classmethod
    def from_dict(cls, data: dict) -> "Report":
        known = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        values["models"] = [ModelStats(**m) for m in data.get("models", [])]
        values["repair"] = [Attempt(**a) for a in data.get("repair", [])]
        return cls(**values)



def load_report(paths: ModelPaths) -> Report | None:
    """The report of ``paths``' reconstruction, if one was written."""
    data = paths.load_report()
    return Report.from_dict(data) if data else None


def save_report(paths: ModelPaths, stage: str, values: dict) -> Report:
    """Write ``stage``'s part of the report (:meth:`ModelPaths.save_report` merges the parts)
    and its Markdown; the whole report is returned.

    Parameters
    ----------
    paths : ModelPaths
        The reconstruction whose ``reports/report.json`` and ``report.md`` are written.
    stage : str
        ``"reconstruct"`` (the counts: replaces the whole report), ``"checked"``,
        ``"selection"`` or ``"dense"``.
    values : dict
        The part's keys, as in :meth:`Report.to_dict`; keys of other parts are ignored.
    """
    merged = paths.save_report(stage, values, lambda d: render_markdown(Report.from_dict(d)))
    return Report.from_dict(merged)


def database_counts(database: Path) -> dict:
    """Images, features and matches as stored in the COLMAP database."""
    with pycolmap.Database.open(str(database)) as db:
        images = db.num_images()
        keypoints = db.num_keypoints()
    matched, verified, inliers = pair_counts(database)
    return {"images": images, "features": keypoints,
            "features_per_image": round(keypoints / images, 1) if images else 0.0,
            "matched_pairs": matched, "verified_pairs": verified, "inlier_matches": inliers}


def build_report(variant: str, database: Path, models: list, costs: CostMeter,
                 warnings: list[str]) -> Report:
    """The report of ``models`` (largest first) built from ``database``."""
    counts = database_counts(database)
    names, links = read_links(database)
    health = link_health(names, links)
    stats = [ModelStats.of(m) for m in models]
    main = stats[0] if stats else ModelStats(0, 0, 0.0, 0.0)
    return Report(
        variant=variant, **counts,
        registered_images=main.registered_images, points3D=main.points3D,
        mean_track_length=main.mean_track_length,
        mean_reprojection_error=main.mean_reprojection_error,
        models=stats, warnings=warnings,
        diagnosis=describe_breaks(names, links, health, models),
        weakest_link=_weakest(health["spanning_tree"]),
        weakest_consecutive_link=_weakest(health["consecutive"]),
        p10_consecutive_link=health["consecutive"]["p10"],
        view_graph=health,
        stages={k: vars(v) for k, v in costs.stages.items()},
        seconds=round(sum(v.seconds for v in costs.stages.values()), 3),
        cameras=[{"model": c.model.name, "width": int(c.width), "height": int(c.height),
                  "focal_length": round(float(c.mean_focal_length()), 2)}
                 for c in (models[0].cameras.values() if models else [])])


def _weakest(links: dict) -> int:
    return links["weakest"][0]["inliers"] if links["weakest"] else 0


def detail_rows(r: Report) -> list[tuple[str, str]]:
    """The lowered SIFT thresholds and the cameras, as the report's table rows (report.md and
    the HTML page show the same)."""
    rows: list[tuple[str, str]] = [("image pairs chosen", r.pairs)] if r.pairs else []
    start = r.options.get("features", {}).get("peak_threshold")
    if r.peak_thresholds and start is not None:
        lowered = [t for t in r.peak_thresholds.values() if t < start]
        rows.append(("images detected again with a lower SIFT threshold",
                     f"{len(lowered)} (lowest {min(lowered):.5f})" if lowered else "0"))
    rows += [(f"camera {k}", f"{c['model']} {c['width']}x{c['height']}, focal length "
              f"{c['focal_length']:.1f} px") for k, c in enumerate(r.cameras)]
    return rows


def render_markdown(report: Report) -> str:
    r = report
    lines = [f"**{r.verdict()}**\n"]
    if r.selection:
        lines.append(f"Selection: {r.selection['verdict']} "
                     f"([tournament chart]({r.selection['chart']}))\n")
    lines += [f"**Checked:** {r.checked}\n"] if r.checked else []
    lines += [f"**Warning:** {w}\n" for w in r.warnings]  # do the originals do better?
    lines += [f"**Split:** {d}\n" for d in r.diagnosis]  # then where the model split, if it did
    lines += [f"**Left out:** {name}: {why}\n" for name, why in r.unreadable.items()]
    lines += [f"# Reconstruction report: features from `{r.variant}`", "",
              "| measure | value |", "|---|---:|"]
    rows = [("images", r.images), ("features", r.features),
            ("features per image (a keypoint counts once per orientation, so this may pass "
             "--max-features)", r.features_per_image),
            ("matched image pairs", r.matched_pairs),
            ("verified image pairs", r.verified_pairs),
            ("inlier matches", r.inlier_matches),
            ("models", len(r.models)),
            ("registered images (largest model)", r.registered_images),
            ("points3D", r.points3D),
            ("mean track length", r.mean_track_length),
            ("mean reprojection error (px)", r.mean_reprojection_error)]
    if r.dense_points is not None:
        rows.append(("dense points", r.dense_points))
    rows += detail_rows(r)
    rows.append(("reconstruct time (s)", r.seconds))
    lines += [f"| {k} | {v} |" for k, v in rows]
    if len(r.models) > 1:
        lines += ["", "| model | registered images | points3D |", "|---:|---:|---:|"]
        lines += [f"| {k} | {m.registered_images} | {m.points3D} |"
                  for k, m in enumerate(r.models)]
    if r.repair:
        lines += ["", "## Repairs tried", "",
                  "| repair | models before | models after | reprojection error | kept | why |",
                  "|---|---|---|---|---|---|"]
        for a in r.repair:
            lines.append(f"| {a.method} | {a.before['models']} | {a.after['models']} | "
                         f"{a.before['mean_reprojection_error']} -> "
                         f"{a.after['mean_reprojection_error']} | "
                         f"{'yes' if a.kept else 'no'} | {a.why} |")
    if r.repairs_waiting:
        lines += ["", f"Not tried yet: {', '.join(r.repairs_waiting)}."]
    if r.per_image:
        lines += ["", "## Features per image (best-per-image)", "",
                  "| variant | images | names |", "|---|---:|---|"]
        lines += [f"| {c} | {len(names)} | {', '.join(names)} |"
                  for c, names in r.per_image.items()]
    lines += ["", "## View graph (verified inlier matches per link)", "",
              "| links | count | median | 10th percentile | weakest (named) |",
              "|---|---:|---:|---:|---|"]
    for key, label in (("consecutive", "consecutive in name order"),
                       ("spanning_tree", "maximum spanning tree")):
        g = r.view_graph[key]
        named = "; ".join(f"{w['images'][0]} - {w['images'][1]}: {w['inliers']}"
                          for w in g["weakest"])
        lines.append(f"| {label} | {g['links']} | {g['median']} | {g['p10']} | {named} |")
    lines.append(f"\nConnected parts of the match graph: {r.view_graph['components']}")
    lines += ["", "| stage | seconds | CPU seconds | peak memory (MB) |", "|---|---:|---:|---:|"]
    stages = dict(r.stages)
    stages.update({f"dense: {k}": v for k, v in (r.dense or {}).get("stages", {}).items()})
    lines += [f"| {k} | {v['seconds']} | {v['cpu_seconds']} | {v['peak_memory_mb']} |"
              for k, v in stages.items()]
    lines += ["", "## Next", "",
              "- `cmapsfm dense -w WS` makes a dense point cloud (and `--mesh` a mesh) from the "
              "original images.",
              "- `cmapsfm export -w WS --format colmap|nerfstudio|ply` writes the model for "
              "COLMAP's GUI, 3D Gaussian Splatting, nerfstudio or MeshLab.",
              "- COLMAP's GUI opens `sparse/0` (File > Import model, images from the input "
              "folder); MeshLab opens `sparse/0/points3D.ply`."]
    return "\n".join(lines) + "\n"
