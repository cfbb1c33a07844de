"""The page's 3D view: a model you can turn, in one file that works offline.

three.js (MIT, pinned in ``tools/viewer/package.json``) and ``tools/viewer/viewer.js`` are
bundled into ``assets/viewer.min.js``, which the page inlines; the model goes in as base64
arrays: points as uint16 steps across their box (6 bytes a point, 3 more for its colour),
cameras as frusta of line segments, the weakest link's two cameras apart so they are drawn in
red. Coordinates are the page's view frame (:func:`cmapsfm.model.frame.frame_of`): x right, y up.
"""

from __future__ import annotations

import base64
import json
from importlib import resources

import numpy as np

from ..model.frame import Frame
from .charts import subsample
from .html import esc
from .scene import Scene

#: The frusta's depth, as a share of the median spacing of neighbouring cameras, and at most
#: this share of the model's extent.
FRUSTUM_DEPTH = 0.8
FRUSTUM_MAX = 0.04
#: Points are drawn this many pixels wide, near or far.
POINT_PX = 2


def _b64(array: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _to_view(xyz: np.ndarray, frame: Frame, origin: np.ndarray) -> np.ndarray:
    """World points into the view frame: x right, y up, z towards the viewer."""
    d = np.asarray(xyz, float).reshape(-1, 3) - origin
    return np.stack([d @ frame.right, d @ frame.up, -(d @ frame.forward)], axis=1)


def cloud_payload(xyz: np.ndarray, rgb: np.ndarray, max_points: int) -> dict:
    """Up to ``max_points`` of ``xyz`` ((N, 3) float, view frame) with their ``rgb`` ((N, 3)
    uint8), quantised to uint16 across their box."""
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)
    if len(xyz) != len(rgb):
        raise ValueError(f"{len(xyz)} points but {len(rgb)} colours")
    keep = subsample(len(xyz), max_points)
    xyz, rgb = xyz[keep], rgb[keep]
    lo = xyz.min(axis=0) if len(xyz) else np.zeros(3)
    hi = xyz.max(axis=0) if len(xyz) else np.ones(3)
    span = np.where(hi - lo > 0, hi - lo, 1.0)
    steps = np.round((xyz - lo) / span * 65535).astype("<u2")
    return {"xyz": _b64(steps), "rgb": _b64(rgb), "lo": lo.tolist(),
            "hi": (lo + span).tolist(), "count": int(len(xyz))}


def frusta(rec, frame: Frame, origin: np.ndarray, depth: float,
           names: set[str] | None = None) -> np.ndarray:
    """Line segments ``(8 * cameras * 2, 3)`` float32 of the registered images' frusta (of
    ``names`` only, when given): apex to the four image corners, and the corners' rectangle,
    ``depth`` in front of each camera."""
    segments = []
    for image in rec.images.values():
        if not image.has_pose or (names is not None and image.name not in names):
            continue
        camera = rec.camera(image.camera_id)
        r = np.asarray(image.cam_from_world().rotation.matrix())
        centre = np.asarray(image.projection_center())
        corners = np.array([[0, 0], [camera.width, 0], [camera.width, camera.height],
                            [0, camera.height]], float)
        rays = np.array([np.append(camera.cam_from_img(c), 1.0) for c in corners])
        ends = centre + depth * (rays / rays[:, 2:3]) @ r
        for k in range(4):
            segments += [centre, ends[k], ends[k], ends[(k + 1) % 4]]
    return _to_view(np.array(segments).reshape(-1, 3), frame, origin).astype("<f4")


def payload(rec, scene: Scene, *, max_points: int, weakest: tuple[str, str] | None = None,
            dense: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """What the viewer draws of ``rec`` (a ``pycolmap.Reconstruction``) and its ``scene``
    (:func:`scene.scene_of`): its points, its cameras (``weakest``'s two apart) and, given as
    ``(xyz, rgb)``, the dense cloud."""
    xyz, rgb, frame = scene.points, scene.colours, scene.frame()
    centres = np.array([c[0] for c in scene.cameras]).reshape(-1, 3)
    origin = np.median(xyz, axis=0) if len(xyz) else centres.mean(axis=0)
    both = np.vstack([xyz, centres])
    lo, hi = np.percentile(_to_view(both, frame, origin), [1, 99], axis=0)
    extent = float(np.linalg.norm(hi - lo)) or 1.0
    spacing = (np.median(np.linalg.norm(np.diff(centres, axis=0), axis=1))
               if len(centres) > 1 else 0.0)
    depth = min(FRUSTUM_DEPTH * spacing, FRUSTUM_MAX * extent) if spacing > 0 \
        else FRUSTUM_MAX * extent
    clouds = {"sparse": cloud_payload(_to_view(xyz, frame, origin), rgb, max_points)}
    if dense is not None:
        clouds["dense"] = cloud_payload(_to_view(dense[0], frame, origin), dense[1],
                                        max_points)
    centre = (lo + hi) / 2
    return {"clouds": clouds, "first": "sparse", "extent": extent,
            "point_size": POINT_PX, "centre": centre.tolist(),
            "eye": (centre + extent * np.array([0.0, 0.4, 0.75])).tolist(),
            "cameras": _b64(frusta(rec, frame, origin, depth)),
            "weakest": _b64(frusta(rec, frame, origin, depth, set(weakest))) if weakest
            else None}


def viewer_html(data: dict, caption: str) -> str:
    """The canvas, its data and the bundled viewer, as one piece of HTML."""
    script = resources.files("cmapsfm.page").joinpath("assets/viewer.min.js").read_text(
        encoding="utf-8")
    buttons = "".join(f'<button type="button" data-cloud="{esc(name)}">{esc(name)}</button>'
                      for name in data["clouds"]) if len(data["clouds"]) > 1 else ""
    blob = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return (f'<div class="viewer">{buttons}<canvas id="viewer3d" width="1200" height="640" '
            f'style="width:100%;height:640px;touch-action:none"></canvas>'
            f'<p class="note">{esc(caption)}</p></div>'
            f'<script type="application/json" id="viewer3d-data">{blob}</script>'
            f"<script>{script}\ncmapsfmViewer.show(document.getElementById('viewer3d'),"
            f"JSON.parse(document.getElementById('viewer3d-data').textContent));</script>")
