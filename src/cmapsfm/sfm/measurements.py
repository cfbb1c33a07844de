"""What each variant reconstructed in a workspace (``reports/measurements.json``), to say
plainly when the original images do better than the variant features came from.

Two measurements are compared only when they were made alike: the same features recipe apart
from the variant (image size, SIFT settings, cameras), the same matching and the same mapper.
"Better" is one rule (:func:`beats_originals`) for the warning, for ``--variant auto``'s
fallback and for its originals check: a variant beats the originals by registering more
images, or as many with clearly more points (``--originals-margin``); a near tie goes to the
originals, whose keypoints sit on pixels nothing has altered.
"""

from __future__ import annotations

from ..core import atomic
from ..core.workspace import Workspace
from ..model.report import Report

#: Features-recipe keys that name the variant rather than how features were made.
_VARIANT_KEYS = ("variant", "enhance", "candidates")


def comparable(a: dict, b: dict) -> bool:
    """Whether two reconstructions' recipes differ in nothing but the variant."""
    def how(recipe: dict) -> tuple:
        features = {k: v for k, v in recipe.get("features", {}).items()
                    if k not in _VARIANT_KEYS}
        return features, recipe.get("matching"), recipe.get("mapping", {}).get("mapper")

    return how(a) == how(b)


def record(ws: Workspace, report: Report, recipe: dict) -> None:
    """Keep ``report``'s registered images and points under its variant."""
    data = atomic.read_json(ws.measurements_path)
    data[report.variant] = {"registered_images": report.registered_images,
                            "points3D": report.points3D, "images": report.images,
                            "recipe": recipe}
    atomic.write_json(ws.measurements_path, data)


def beats_originals(variant: tuple[int, int], originals: tuple[int, int],
                    margin: float) -> bool:
    """Whether a variant's (registered images, points) beat the originals': more images, or
    as many with more than ``1 + margin`` times their points."""
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    return variant[0] > originals[0] or (variant[0] == originals[0]
                                         and variant[1] > originals[1] * (1 + margin))


def originals_do_better(ws: Workspace, variant: str, recipe: dict,
                        counts: tuple[int, int] | None = None, *,
                        margin: float) -> str | None:
    """A plain sentence when the originals, measured here with a comparable recipe, do at
    least as well as ``variant`` (``counts``: its registered images and points; default: as
    measured here) by :func:`beats_originals`; else ``None``."""
    if variant == "original":
        return None
    data = atomic.read_json(ws.measurements_path)
    orig = data.get("original")
    if orig is None or not comparable(orig.get("recipe", {}), recipe):
        return None
    if counts is None:
        measured = data.get(variant)
        if measured is None or not comparable(measured.get("recipe", {}), recipe):
            return None
        counts = (measured["registered_images"], measured["points3D"])
    var, orig_counts = tuple(counts), (orig["registered_images"], orig["points3D"])
    if beats_originals(var, orig_counts, margin):
        return None
    how = "better than" if orig_counts > var else "as well as"
    near = "" if orig_counts >= var else \
        f", within the {margin * 100:g}% margin a variant must clear"
    return (f"the original images do {how} '{variant}': {orig_counts[0]} registered images "
            f"and {orig_counts[1]} points against {var[0]} and {var[1]}{near}")
