"""What each variant reconstructed in a workspace (``reports/measurements.json``), to say
plainly when the original images do better than the variant features came from."""

from __future__ import annotations

from ..core import atomic
from ..core.options import ReconstructOptions
from ..core.workspace import Workspace
from .report import Report


def _measurements(ws: Workspace) -> dict:
    return atomic.read_json(ws.measurements_path)


def _comparable(recipe: dict, opts: ReconstructOptions) -> bool:
    """A measurement counts only if it was made with the same matcher and mapper."""
    return recipe.get("matching", {}).get("matcher") == opts.matcher and \
        recipe.get("mapping", {}).get("mapper") == opts.mapper


def record(ws: Workspace, report: Report, recipe: dict) -> None:
    """Keep ``report``'s registered images and points under its variant."""
    data = _measurements(ws)
    data[report.variant] = {"registered_images": report.registered_images,
                            "points3D": report.points3D, "images": report.images,
                            "recipe": recipe}
    atomic.write_json(ws.measurements_path, data)


def better_than(ws: Workspace, variant: str, opts: ReconstructOptions
                ) -> tuple[str, str] | None:
    """``("original", sentence)`` when the originals, measured here with comparable options,
    registered more images (then more points) than ``variant``; else ``None``."""
    data = {k: v for k, v in _measurements(ws).items() if _comparable(v.get("recipe", {}), opts)}
    if variant not in data or "original" not in data or variant == "original":
        return None
    mine, orig = data[variant], data["original"]
    if (orig["registered_images"], orig["points3D"]) > (mine["registered_images"],
                                                        mine["points3D"]):
        return "original", (
            f"the original images do better than '{variant}': {orig['registered_images']} "
            f"registered images and {orig['points3D']} points against "
            f"{mine['registered_images']} and {mine['points3D']}; using the originals")
    return None


def warning_against_originals(ws: Workspace, variant: str, models: list,
                              opts: ReconstructOptions) -> str | None:
    """A sentence for the report when the originals registered more images or points."""
    if variant == "original":
        return None
    data = _measurements(ws).get("original")
    if not data or not _comparable(data.get("recipe", {}), opts):
        return None
    reg, pts = models[0].num_reg_images(), models[0].num_points3D()
    if reg < data["registered_images"] or pts < data["points3D"]:
        return (f"features from '{variant}' registered {reg} images with {pts} points; the "
                f"original images registered {data['registered_images']} with "
                f"{data['points3D']} points. The originals do better here.")
    return None
