"""Points of the scene found in the model: ArUco or AprilTag markers triangulated through the
model's cameras, and the model point seen nearest a pixel of an original image (``scale``'s
``--markers`` and ``--distance``, and the control points of ``--gcp``).

Markers are found by OpenCV's ``cv2.aruco`` in the ORIGINAL image of every registered view;
each corner seen in two or more views is triangulated (linear least squares on the undistorted
rays) and kept if it reprojects within :data:`MAX_REPROJECTION_PX` in every view.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import progress
from ..core.errors import InputError, OptionsError
from ..core.executor import Executor, using
from ..image.imageio import read_image

#: ``IMG:X,Y``: a pixel of an original image.
PIXEL = re.compile(r"^(.+):(-?[\d.]+),(-?[\d.]+)$")

#: A triangulated corner is kept only if it reprojects this close in every view that saw it.
MAX_REPROJECTION_PX = 2.0
#: How far from a given pixel (``--distance``, ``--gcp``) the observation of its point may lie.
NEAREST_PX = 8.0


# -- finding markers and triangulating them -------------------------------------------------------
def marker_dictionary(name: str):
    """OpenCV's predefined dictionary ``name`` (``DICT_4X4_50``, ``4x4_50``, ``APRILTAG_36h11``)."""
    import cv2

    key = "DICT_" + re.sub(r"^DICT_", "", name.strip(), flags=re.IGNORECASE).upper()
    if not hasattr(cv2.aruco, key):
        known = sorted({n[5:] for n in dir(cv2.aruco) if n.startswith("DICT_") and
                        n.upper() == n})
        raise OptionsError(f"unknown marker dictionary {name!r} (known: {', '.join(known)})")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


def detect_markers(image: np.ndarray, dictionary) -> dict[int, np.ndarray]:
    """``{marker id: (4, 2) corners}`` found in ``image`` (H x W x 3 or H x W, uint8), in
    COLMAP's pixel convention (the first pixel's centre at (0.5, 0.5)), corner order as
    OpenCV gives it (top-left, top-right, bottom-right, bottom-left of the marker). A marker
    seen twice in one image (two printed copies) is left out: its corners are ambiguous."""
    import cv2

    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"need an H x W (x 3) uint8 image, got {image.dtype} {image.shape}")
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    # OpenCV 5's default (0.125 of the perimeter) drops a large marker whose border's inner
    # contour lies near its outer one, keeping the one that does not decode
    params.minMarkerDistanceRate = 0.05
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary, params).detectMarkers(gray)
    if ids is None:
        return {}
    ids = np.asarray(ids).ravel().tolist()
    luma = gray.astype(np.float32)
    return {i: refine_corners(luma, np.asarray(c, np.float64).reshape(4, 2)) + 0.5
            for i, c in zip(ids, corners) if ids.count(i) == 1}


#: Points sampled along each side of a marker, and how far across it (pixels) each looks.
EDGE_SAMPLES, EDGE_REACH = 24, 3.0


def refine_corners(gray: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """``corners`` (4 x 2, OpenCV's pixel centres) of a dark quadrilateral on a light ground,
    moved to where its sides cross half-way between dark and light: each side is a line
    fitted to those crossings, each corner the meeting of two sides. The detector's corners
    lie inside the square (its contour runs through the dark pixels, and corner refinement
    is biased inwards at a convex corner): on the test scene's 40-pixel markers its sides
    came out 0.7% short with OpenCV's subpixel refinement, 0.01% long with this."""
    import cv2

    lines = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        along = (b - a) / np.linalg.norm(b - a)
        out = np.array([along[1], -along[0]])  # OpenCV's corners run clockwise on screen
        if np.dot(out, a - corners.mean(0)) < 0:
            out = -out
        offsets = np.linspace(-EDGE_REACH, EDGE_REACH, 61)
        found = []
        for t in np.linspace(0.15, 0.85, EDGE_SAMPLES):
            p = a + t * (b - a)
            xy = (p[None] + offsets[:, None] * out[None]).astype(np.float32)
            profile = cv2.remap(gray, xy[:, 0][None], xy[:, 1][None], cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)[0]
            level = (profile.min() + profile.max()) / 2
            above = np.nonzero(profile >= level)[0]
            if profile.max() - profile.min() < 10 or not len(above) or above[0] == 0:
                continue
            j = above[0]  # first light sample going out: the crossing is before it
            s = offsets[j - 1] + (level - profile[j - 1]) / (profile[j] - profile[j - 1]) * \
                (offsets[j] - offsets[j - 1])
            found.append(p + s * out)
        if len(found) < EDGE_SAMPLES // 2:
            return corners
        pts = np.asarray(found)
        centre = pts.mean(0)
        direction = np.linalg.svd(pts - centre)[2][0]
        lines.append((centre, direction))
    refined = []
    for k in range(4):  # corner k is where side k-1 meets side k
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        t = np.linalg.solve(np.column_stack([d1, -d2]), p2 - p1)
        refined.append(p1 + t[0] * d1)
    refined = np.asarray(refined)
    return refined if np.abs(refined - corners).max() < EDGE_REACH else corners


def triangulate(rays: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The point nearest, in the least-squares sense, to each view's ray: ``rays`` holds
    ``(P, xy)`` with ``P`` a 3 x 4 world-to-camera matrix and ``xy`` the point's undistorted
    normalised image coordinates in that view (the DLT)."""
    if len(rays) < 2:
        raise ValueError(f"need at least 2 views to triangulate, got {len(rays)}")
    rows = []
    for P, (x, y) in rays:
        rows += [x * P[2] - P[0], y * P[2] - P[1]]
    X = np.linalg.svd(np.asarray(rows))[2][-1]
    return X[:3] / X[3]


def _reprojection_px(camera, P: np.ndarray, X: np.ndarray, xy_px: np.ndarray) -> float:
    local = P[:, :3] @ X + P[:, 3]
    if local[2] <= 0:
        return np.inf
    return float(np.linalg.norm(camera.img_from_cam(local[None], False)[0] - xy_px))


@dataclass(frozen=True)
class FindMarkers:
    """The executor's task: the markers of ``dictionary`` in one original image."""

    images: Path
    dictionary: str

    def __call__(self, name: str) -> dict[int, np.ndarray]:
        return detect_markers(read_image(self.images / name), marker_dictionary(self.dictionary))


def marker_corners(rec, images: Path, dictionary: str, executor: Executor | None = None
                   ) -> dict[int, dict]:
    """Each marker seen in two or more registered views: ``{id: {"views": n, "corners":
    (4, 3) world points, NaN for a corner that did not triangulate}}``. The images are
    searched on ``executor`` (default: a local pool)."""
    seen: dict[int, list[tuple[int, np.ndarray]]] = {}
    registered = [rec.image(i) for i in sorted(rec.reg_image_ids())]
    with progress.bar("markers", len(registered)) as advance, using(executor) as pool:
        for outcome in pool.map(FindMarkers(images, dictionary), [im.name for im in registered]):
            for marker, corners in outcome.get().items():
                seen.setdefault(marker, []).append((registered[outcome.index].image_id, corners))
            advance(1)
    out = {}
    for marker, sightings in sorted(seen.items()):
        if len(sightings) < 2:
            continue
        world = np.full((4, 3), np.nan)
        for k in range(4):
            views = []
            for image_id, corners in sightings:
                image = rec.image(image_id)
                views.append((rec.camera(image.camera_id), image.cam_from_world().matrix(),
                              corners[k]))
            X = triangulate([(P, camera.cam_from_img(xy[None])[0]) for camera, P, xy in views])
            if all(_reprojection_px(c, P, X, xy) <= MAX_REPROJECTION_PX for c, P, xy in views):
                world[k] = X
        out[marker] = {"views": len(sightings), "corners": world}
    return out


def marker_sides(corners: dict[int, dict]) -> dict[int, list[float]]:
    """The four side lengths (model units) of each marker whose four corners triangulated."""
    return {m: [float(np.linalg.norm(c["corners"][k] - c["corners"][(k + 1) % 4]))
                for k in range(4)]
            for m, c in corners.items() if np.isfinite(c["corners"]).all()}


def nearest_point(rec, name: str, x: float, y: float) -> tuple[int, float]:
    """The id of the 3D point whose observation in image ``name`` lies nearest ``(x, y)``, and
    its distance in pixels; an :class:`InputError` naming the image when there is none within
    :data:`NEAREST_PX`."""
    image = rec.find_image_with_name(name)
    if image is None or not image.has_pose:
        raise InputError("not a registered image of the model", name)
    best, best_px = -1, np.inf
    for point in image.points2D:
        if point.has_point3D():
            px = float(np.hypot(point.xy[0] - x, point.xy[1] - y))
            if px < best_px:
                best, best_px = point.point3D_id, px
    if best_px > NEAREST_PX:
        raise InputError(f"no model point within {NEAREST_PX:g} px of ({x:g}, {y:g}) "
                         f"(nearest: {best_px:.1f} px); pick a pixel on a feature the model "
                         "triangulated (the page's model view shows them)", name)
    return best, best_px


def parse_pixel(text: str, flag: str) -> tuple[str, float, float]:
    """``IMG:X,Y`` as ``(image name, x, y)``; an :class:`OptionsError` naming ``flag``."""
    match = PIXEL.match(text.strip())
    if not match:
        raise OptionsError(f"{flag}: {text!r} is not IMG:X,Y (a pixel of an original image)")
    return match.group(1), float(match.group(2)), float(match.group(3))
