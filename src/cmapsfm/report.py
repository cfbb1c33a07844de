"""What a reconstruction achieved, counted from the database and the models (never estimated),
and the cost of each stage: wall time, CPU time and peak memory."""

from __future__ import annotations

import json
import resource
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from . import atomic
from .colmap import pycolmap


@dataclass
class StageCost:
    seconds: float
    cpu_seconds: float
    peak_memory_mb: float


@dataclass
class WorkerCost:
    """CPU seconds and peak memory that worker processes report for their own work (their CPU
    is not in this process's ``RUSAGE_CHILDREN``: forkserver workers are not our children)."""

    cpu_seconds: float = 0.0
    peak_memory_mb: float = 0.0

    def add(self, cpu_seconds: float, peak_memory_mb: float) -> None:
        self.cpu_seconds += cpu_seconds
        self.peak_memory_mb = max(self.peak_memory_mb, peak_memory_mb)


@dataclass
class CostMeter:
    """Wall, CPU (this process and its workers) and peak resident memory per stage."""

    stages: dict[str, StageCost] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str) -> Iterator[WorkerCost]:
        """Measure the block; workers' own costs are added to the yielded :class:`WorkerCost`."""
        _reset_peak_memory()
        wall = time.perf_counter()
        cpu = _cpu_seconds()
        workers = WorkerCost()
        try:
            yield workers
        finally:
            self.stages[name] = StageCost(
                seconds=round(time.perf_counter() - wall, 3),
                cpu_seconds=round(_cpu_seconds() - cpu + workers.cpu_seconds, 3),
                peak_memory_mb=round(max(_peak_memory_mb(), workers.peak_memory_mb), 1))


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _reset_peak_memory() -> None:
    """Reset this process's high-water mark (Linux: ``5`` into ``clear_refs``), so each stage
    reports its own peak; elsewhere the peak is since the process started."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def own_peak_memory_mb() -> float:
    """Peak resident memory of the calling process since it started, in MB (for workers)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _peak_memory_mb() -> float:
    """Peak resident memory of this process (since the last reset) or of any worker, in MB."""
    own = 0.0
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                own = float(line.split()[1]) / 1024
    except OSError:
        own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return max(own, kids)


def database_counts(database: Path) -> dict:
    """Images, features and matches as stored in the COLMAP database."""
    from .matching import pair_counts

    with pycolmap.Database.open(str(database)) as db:
        images = db.num_images()
        keypoints = db.num_keypoints()
    matched, verified, inliers = pair_counts(database)
    return {"images": images, "features": keypoints,
            "features_per_image": round(keypoints / images, 1) if images else 0.0,
            "matched_pairs": matched, "verified_pairs": verified, "inlier_matches": inliers}


def model_stats(rec) -> dict:
    """Registered images, points, track length and reprojection error of one model."""
    return {"registered_images": rec.num_reg_images(), "points3D": rec.num_points3D(),
            "mean_track_length": round(rec.compute_mean_track_length(), 3),
            "mean_reprojection_error": round(rec.compute_mean_reprojection_error(), 4),
            "mean_observations_per_image":
                round(rec.compute_mean_observations_per_reg_image(), 1)}


def build_report(variant: str, database: Path, models: list, costs: CostMeter,
                 warnings: list[str]) -> dict:
    from .viewgraph import describe_breaks, link_health, read_links

    counts = database_counts(database)
    names, links = read_links(database)
    health = link_health(names, links)
    stats = [model_stats(m) for m in models]
    main = stats[0] if stats else {"registered_images": 0, "points3D": 0,
                                   "mean_track_length": 0.0, "mean_reprojection_error": 0.0}
    return {
        "variant": variant, **counts,
        "registered_images": main["registered_images"], "points3D": main["points3D"],
        "mean_track_length": main["mean_track_length"],
        "mean_reprojection_error": main["mean_reprojection_error"],
        "models": stats, "warnings": warnings,
        "diagnosis": describe_breaks(names, links, health, models),
        "weakest_link": _weakest(health["spanning_tree"]),
        "weakest_consecutive_link": _weakest(health["consecutive"]),
        "p10_consecutive_link": health["consecutive"]["p10"],
        "view_graph": health,
        "stages": {k: vars(v) for k, v in costs.stages.items()},
        "seconds": round(sum(v.seconds for v in costs.stages.values()), 3),
    }


def _weakest(links: dict) -> int:
    return links["weakest"][0]["inliers"] if links["weakest"] else 0


def summary(report: dict) -> dict:
    """The ``--json`` object of ``reconstruct``."""
    return {"images": report["images"], "registered_images": report["registered_images"],
            "models": [m["registered_images"] for m in report["models"]],
            "points3D": report["points3D"], "features_per_image": report["features_per_image"],
            "inlier_matches": report["inlier_matches"],
            "weakest_link": report.get("weakest_link", 0),
            "weakest_consecutive_link": report.get("weakest_consecutive_link", 0),
            "mean_track_length": report["mean_track_length"],
            "mean_reprojection_error": report["mean_reprojection_error"],
            "seconds": report["seconds"]}


def write_report(report: dict, json_path: Path, md_path: Path) -> None:
    atomic.write_text(json_path, json.dumps(report, indent=1) + "\n")
    atomic.write_text(md_path, render_markdown(report))


def render_markdown(report: dict) -> str:
    lines = []
    for w in report["warnings"]:  # the first line says it when the originals did better
        lines.append(f"**Warning:** {w}\n")
    for d in report.get("diagnosis", []):  # then where the model split, if it did
        lines.append(f"**Split:** {d}\n")
    lines += [f"# Reconstruction report: features from `{report['variant']}`", "",
              "| measure | value |", "|---|---:|"]
    rows = [("images", report["images"]), ("features", report["features"]),
            ("features per image", report["features_per_image"]),
            ("matched image pairs", report["matched_pairs"]),
            ("verified image pairs", report["verified_pairs"]),
            ("inlier matches", report["inlier_matches"]),
            ("models", len(report["models"])),
            ("registered images (largest model)", report["registered_images"]),
            ("points3D", report["points3D"]),
            ("mean track length", report["mean_track_length"]),
            ("mean reprojection error (px)", report["mean_reprojection_error"])]
    if "dense_points" in report:
        rows.append(("dense points", report["dense_points"]))
    lines += [f"| {k} | {v} |" for k, v in rows]
    if len(report["models"]) > 1:
        lines += ["", "| model | registered images | points3D |", "|---:|---:|---:|"]
        lines += [f"| {k} | {m['registered_images']} | {m['points3D']} |"
                  for k, m in enumerate(report["models"])]
    if report.get("repair"):
        lines += ["", "## Repairs tried", "",
                  "| repair | models before | models after | reprojection error | kept | why |",
                  "|---|---|---|---|---|---|"]
        for a in report["repair"]:
            lines.append(f"| {a['method']} | {a['before']['models']} | {a['after']['models']} | "
                         f"{a['before']['mean_reprojection_error']} -> "
                         f"{a['after']['mean_reprojection_error']} | "
                         f"{'yes' if a['kept'] else 'no'} | {a['why']} |")
    if report.get("per_image"):
        lines += ["", "## Features per image (best-per-image)", "",
                  "| variant | images | names |", "|---|---:|---|"]
        lines += [f"| {c} | {len(names)} | {', '.join(names)} |"
                  for c, names in report["per_image"].items()]
    if "view_graph" in report:
        lines += ["", "## View graph (verified inlier matches per link)", "",
                  "| links | count | median | 10th percentile | weakest (named) |",
                  "|---|---:|---:|---:|---|"]
        for key, label in (("consecutive", "consecutive in name order"),
                           ("spanning_tree", "maximum spanning tree")):
            g = report["view_graph"][key]
            named = "; ".join(f"{w['images'][0]} - {w['images'][1]}: {w['inliers']}"
                              for w in g["weakest"])
            lines.append(f"| {label} | {g['links']} | {g['median']} | {g['p10']} | {named} |")
        lines.append(f"\nConnected parts of the match graph: {report['view_graph']['components']}")
    lines += ["", "| stage | seconds | CPU seconds | peak memory (MB) |", "|---|---:|---:|---:|"]
    stages = dict(report["stages"])
    stages.update({f"dense: {k}": v for k, v in report.get("dense", {}).get("stages", {}).items()})
    lines += [f"| {k} | {v['seconds']} | {v['cpu_seconds']} | {v['peak_memory_mb']} |"
              for k, v in stages.items()]
    return "\n".join(lines) + "\n"
