"""When a model counts as a result: enough images, and enough points on them.

A mapper may leave a scrap: two images and a few dozen points of a passing fish, or five frames
of open water with 48 points. Such a model is not a reconstruction, and a batch script reading
exit 0 would count the dive as done. A model counts only when it registers at least the minimum
model size (``--min-model-size``, lowered to half the images for small sets) and holds at least
:data:`FLOOR` points per registered image at a mean track length of at least
``FLOOR.track_length``. The thresholds were set on the shared datasets
(``benchmarks/model_floor.py``, ``docs/performance.md``): every real model there is well above
them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Floor:
    points_per_image: float
    track_length: float


#: What a model must hold, per registered image and per point, to count.
FLOOR = Floor(points_per_image=40.0, track_length=2.2)


def min_model_size(wanted: int, num_images: int) -> int:
    """``--min-model-size``, lowered to half the images for small sets (at least 2)."""
    return max(2, min(wanted, num_images // 2))


def verdict(rec, num_images: int, wanted: int) -> tuple[bool, str]:
    """``(counts, why not)`` for one pycolmap reconstruction of ``num_images`` images."""
    registered, points = rec.num_reg_images(), rec.num_points3D()
    size = min_model_size(wanted, num_images)
    per_image = points / registered if registered else 0.0
    track = rec.compute_mean_track_length() if points else 0.0
    if registered < size:
        return False, (f"{registered} of {num_images} images registered, fewer than the "
                       f"minimum model size ({size})")
    if per_image < FLOOR.points_per_image:
        return False, (f"{points} points on {registered} images ({per_image:.1f} per image, "
                       f"fewer than {FLOOR.points_per_image:.0f})")
    if track < FLOOR.track_length:
        return False, (f"mean track length {track:.2f} (less than {FLOOR.track_length}): "
                       "its points are barely seen twice")
    return True, ""


def split(models: list, num_images: int, wanted: int) -> tuple[list, list, list[str]]:
    """``(usable models, fragments, why each fragment does not count)``, order kept."""
    usable, fragments, reasons = [], [], []
    for rec in models:
        ok, why = verdict(rec, num_images, wanted)
        if ok:
            usable.append(rec)
        else:
            fragments.append(rec)
            reasons.append(why)
    return usable, fragments, reasons
