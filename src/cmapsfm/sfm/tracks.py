"""Does a model's scale carry from one end to the other?

Two images fix the direction between their cameras, not its length: that takes a point a
third image sees too. The incremental mapper registers each image against points it has
already triangulated, so its scale carries by construction; the global mapper (GLOMAP)
places all cameras at once and can join two parts of a survey through a stretch whose links
share only two-view tracks, at a scale nothing measured: a model that holds every image and
passes every rail that compares it with the model it replaced, with one side tens of percent
of the extent out of place (``tests/test_bridge_repair.py`` makes one). So a global model
must also be one part when images are linked only through the points that three or more
images see.
"""

from __future__ import annotations

from collections import Counter

from ..core.graph import parts

#: Images are linked when they share at least this many points that a third image sees too.
MIN_SCALE_POINTS = 5


def scale_parts(model, min_points: int = MIN_SCALE_POINTS) -> list[list[str]]:
    """The registered images of ``model`` (a ``pycolmap.Reconstruction``) in parts whose
    scale is tied: images are linked when they share ``min_points`` points with tracks of
    three or more images; largest part first, names in order."""
    names = {i: im.name for i, im in model.images.items() if im.has_pose}
    shared: Counter = Counter()
    for point in model.points3D.values():
        seen = sorted({e.image_id for e in point.track.elements} & names.keys())
        if len(seen) >= 3:  # neighbours in the track: enough to connect every image it has
            shared.update(zip(seen, seen[1:]))
    links = {(names[a], names[b]): count for (a, b), count in shared.items()
             if count >= min_points}
    return parts(sorted(names.values()), links)


def unscaled(model) -> str | None:
    """Why the scale of ``model`` does not carry through it (more than one part of
    :func:`scale_parts`), or ``None`` when it does."""
    parts = scale_parts(model)
    if len(parts) <= 1:
        return None
    loose = sorted(n for p in parts[1:] for n in p)
    return (f"its scale does not carry through: {len(parts)} parts share fewer than "
            f"{MIN_SCALE_POINTS} points seen by three images ({len(loose)} image(s) apart "
            f"from the largest part, e.g. {', '.join(loose[:3])})")
