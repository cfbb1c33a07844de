"""Ground control points: the model fitted onto surveyed coordinates, check points held out.

``--gcp FILE`` is a CSV with a header row naming its columns: ``id, x, y, z`` and, optional,
``accuracy`` (metres, the point's standard deviation per axis: it weights the fit) and
``check`` (1, yes or true: a check point, left out of the fit). An ``id`` is a marker id of
``--markers`` (the marker's centre, the mean of its four triangulated corners) or
``"IMG:X,Y"``, quoted for its comma (the model point observed nearest that pixel of an
original image, as ``--distance`` finds it).

The fit is the weighted similarity (Umeyama 1991: :func:`cmapsfm.model.groundtruth.similarity`)
from the control points' model positions to their coordinates. A control point whose residual
exceeds :data:`OUTLIER_FACTOR` times the others' median (and :data:`OUTLIER_FLOOR_M`) is named
and left out, and the fit made again; one that the model does not see is named. The check
points' errors, in the fitted frame, are the survey's accuracy as Metashape and OpenDroneMap
report it (RMSE in x, y, z and in all). Where the points state their accuracy, the error less
what that accuracy explains is estimated too (:func:`estimated_error`): the check RMSE
measures the check points' own survey noise as well as the model.

The model is fitted onto the coordinates less an offset (:func:`origin`: their mean to the
nearest :data:`ORIGIN_STEP` metres), so that a model in UTM or national grid coordinates keeps
millimetres in the 32-bit floats of COLMAP's PLY clouds and meshes; the GeoTIFFs, the LAS/LAZ
cloud and the change map add it back in 64 bits.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.executor import Executor
from ..core.similarity import Similarity
from ..model.groundtruth import similarity
from .markers import PIXEL, marker_corners, nearest_point, parse_pixel

#: A control point fits "far worse than the rest" beyond this many times their median residual.
OUTLIER_FACTOR = 5.0
#: ... and beyond this many metres (a fit to a few millimetres does not reject at 2 mm).
OUTLIER_FLOOR_M = 0.01
TRUE = {"1", "yes", "true", "y", "check"}
#: The model's origin in the control points' frame is a multiple of this many metres.
ORIGIN_STEP = 1000.0
#: Draws of the control points' stated accuracy carried through the fit (seeded: the same
#: points give the same estimate).
DRAWS = 200


@dataclass(frozen=True)
class ControlPoint:
    id: str
    xyz: tuple[float, float, float]
    accuracy: float = 0.0
    check: bool = False


def read_gcp(path: str | Path) -> list[ControlPoint]:
    """The control points of a ``--gcp`` CSV (see the module docstring); an
    :class:`InputError` naming the file and line for anything else."""
    path = Path(path)
    try:
        rows = list(csv.reader(path.read_text(encoding="utf-8-sig").splitlines()))
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read control points: {getattr(err, 'strerror', err)}",
                         path) from None
    rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
    header = [c.strip().lower() for c in rows[0]] if rows else []
    if not {"id", "x", "y", "z"} <= set(header):
        raise InputError("control points need a header row with id, x, y, z (and optional "
                         "accuracy, check)", path)
    points, seen = [], set()
    for line, row in enumerate(rows[1:], start=2):
        cell = dict(zip(header, (c.strip() for c in row)))
        try:
            xyz = tuple(float(cell[c]) for c in "xyz")
            accuracy = float(cell.get("accuracy") or 0.0)
        except (KeyError, ValueError):
            raise InputError(f"line {line}: x, y, z (and accuracy) must be numbers", path) \
                from None
        if not np.isfinite(xyz).all() or not accuracy >= 0 or not cell.get("id"):
            raise InputError(f"line {line}: needs an id, finite x, y, z, accuracy >= 0", path)
        if not (cell["id"].isdigit() or PIXEL.match(cell["id"])):
            raise InputError(f"line {line}: id {cell['id']!r} is neither a marker id nor "
                             "IMG:X,Y (a pixel of an original image)", path)
        if cell["id"] in seen:
            raise InputError(f"line {line}: control point {cell['id']!r} listed twice", path)
        seen.add(cell["id"])
        points.append(ControlPoint(cell["id"], xyz, accuracy,
                                   cell.get("check", "").lower() in TRUE))
    if not points:
        raise InputError("no control points in the file", path)
    return points


def locate(rec, images: Path, points: list[ControlPoint], markers: str,
           executor: Executor | None = None) -> dict[str, np.ndarray]:
    """Each control point's position in the model, for those the model sees."""
    found: dict[str, np.ndarray] = {}
    marker_ids = [p.id for p in points if p.id.isdigit()]
    if marker_ids:
        if not markers:
            raise InputError(f"control point {marker_ids[0]} is a marker id: name the "
                             "markers' dictionary with --markers")
        corners = marker_corners(rec, images, markers, executor)
        for pid in marker_ids:
            c = corners.get(int(pid), {}).get("corners")
            if c is not None and np.isfinite(c).all():
                found[pid] = c.mean(axis=0)
    for p in points:
        if not p.id.isdigit():
            name, x, y = parse_pixel(p.id, "--gcp")
            try:
                found[p.id] = np.asarray(rec.point3D(nearest_point(rec, name, x, y)[0]).xyz)
            except InputError:
                continue  # not seen: named in the result
    return found


@dataclass
class ControlFit:
    #: From the model onto the control points' coordinates less ``offset``.
    move: Similarity
    points: dict[str, dict]
    control_rmse_m: float
    check_rmse_m: dict[str, float] | None
    #: :func:`estimated_error`, when a point states its accuracy.
    estimated_error_m: dict[str, float | str] | None = None
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def summary(self) -> dict:
        return {"points": self.points, "control_rmse_m": round(self.control_rmse_m, 5),
                "check_rmse_m": self.check_rmse_m, "estimated_error_m": self.estimated_error_m,
                "offset": list(self.offset)}


def origin(points: list[ControlPoint]) -> np.ndarray:
    """Where the model's origin lies in the control points' frame: their mean, to the nearest
    :data:`ORIGIN_STEP` (zero for a site grid of a few hundred metres about its own origin)."""
    return np.round(np.mean([p.xyz for p in points], axis=0) / ORIGIN_STEP) * ORIGIN_STEP


def fit(points: list[ControlPoint], found: dict[str, np.ndarray], source: Path) -> ControlFit:
    """Fit the model onto the control points it sees less their :func:`origin`, reject those
    that fit far worse, and measure the check points; see the module docstring."""
    offset = origin(points)
    status = {p.id: ("check" if p.check else "control") if p.id in found else "not seen"
              for p in points}
    use = [p for p in points if status[p.id] == "control"]
    while True:
        if len(use) < 3:
            raise InputError(f"{len(use)} control point(s) seen in the model, need 3 (not "
                             f"seen: {_names(status, 'not seen')}; rejected: "
                             f"{_names(status, 'rejected')})", source)
        src = np.array([found[p.id] for p in use])
        dst = np.array([p.xyz for p in use]) - offset
        spread = np.linalg.svd(src - src.mean(0), compute_uv=False)
        if spread[1] <= 1e-12 * max(spread[0], 1e-300):
            raise InputError("control points: the points are collinear or coincide: no "
                             "similarity fits them", source)
        weights = np.array([1.0 / max(p.accuracy, 1e-3) ** 2 for p in use])
        move = Similarity(*similarity(src, dst, weights))
        residual = np.linalg.norm(move.points(src) - dst, axis=1)
        median = float(np.median(residual))
        worst = int(np.argmax(residual))
        if len(use) > 3 and residual[worst] > max(OUTLIER_FACTOR * median, OUTLIER_FLOOR_M):
            status[use[worst].id] = "rejected"
            use = use[:worst] + use[worst + 1:]
            continue
        break
    out: dict[str, dict] = {}
    checks = []
    for p in points:
        record = {"use": status[p.id], "xyz": list(p.xyz)}
        if p.id in found:
            error = move.points(found[p.id][None])[0] - (np.asarray(p.xyz) - offset)
            record["error_m"] = [round(float(e), 5) for e in error]
            if status[p.id] == "check":
                checks.append(error)
        out[p.id] = record
    control = residual if len(residual) else np.zeros(1)
    held_out = [p for p in points if status[p.id] == "check"]
    estimate = None
    if any(p.accuracy > 0 for p in use + held_out):
        estimate = estimated_error(
            move, src, dst, weights, np.array([p.accuracy for p in use]),
            np.array([found[p.id] for p in held_out]).reshape(-1, 3),
            np.array([p.accuracy for p in held_out]), np.array(checks).reshape(-1, 3))
    return ControlFit(move, out, float(np.sqrt(np.mean(control ** 2))),
                      _rmse(np.array(checks)) if checks else None, estimate,
                      tuple(float(v) for v in offset))


def estimated_error(move: Similarity, src: np.ndarray, dst: np.ndarray, weights: np.ndarray,
                    accuracy: np.ndarray, check_src: np.ndarray, check_accuracy: np.ndarray,
                    check_errors: np.ndarray) -> dict[str, float | str]:
    """The error of the fit ``move``, less what the points' stated accuracy explains.

    A check point's error against its surveyed coordinates holds three parts: the fit's own
    error (the control points' survey noise carried through the similarity), the model's
    error, and the check point's survey noise, which is not the model's. Where the survey is
    noisier than the model the last dominates, and the check RMSE overstates the model's
    error several times (``benchmarks/check_points.py``). So: the first part by drawing the
    control points' coordinates ``DRAWS`` times within their ``accuracy`` (metres, one
    standard deviation per axis) and fitting again; the second from the residuals at every
    point (controls (n, 3) ``src`` onto ``dst`` with ``weights``, checks (m, 3) ``check_src``
    with ``check_errors``), less what the stated accuracies and the first part explain, over
    their 3n - 7 + 3m degrees of freedom, where that excess is more than the accuracies' own
    scatter explains (zero otherwise: the model's error is not resolved below the survey's).
    The estimate is as good as the stated accuracies, and an expectation: the fit's error in
    one survey comes from its control points' noise, which no residual shows.
    """
    at = check_src if len(check_src) else src
    fitted = move.points(at)
    rng = np.random.default_rng(0)
    carried = np.zeros(len(at))
    for _ in range(DRAWS):
        drawn = dst + rng.normal(size=dst.shape) * accuracy[:, None]
        carried += np.sum((Similarity(*similarity(src, drawn, weights)).points(at) - fitted) ** 2,
                          axis=1)
    carried /= DRAWS
    n, m = len(src), len(check_src)
    freedom = 3 * n - 7 + 3 * m
    residual = float(np.sum((move.points(src) - dst) ** 2))
    explained = (3 * n - 7) / n * float(np.sum(accuracy ** 2)) + 3 * float(
        np.sum(check_accuracy ** 2)) + (float(np.sum(carried)) if m else 0.0)
    # the stated accuracies' own scatter of that sum: an excess within twice it is noise, and
    # clipping noise at zero would call it the model's error
    scatter = np.sqrt(2 * ((3 * n - 7) / n * float(np.sum(accuracy ** 4)) +
                           3 * float(np.sum(check_accuracy ** 4))))
    excess = residual + float(np.sum(check_errors ** 2)) - explained
    own = 3 * excess / freedom if freedom > 0 and excess > 2 * scatter else 0.0
    fit_part = float(np.mean(carried))
    return {"total": round(float(np.sqrt(fit_part + own)), 5),
            "from_control_accuracy": round(float(np.sqrt(fit_part)), 5),
            "model": round(float(np.sqrt(own)), 5),
            "at": "check points" if m else "control points"}


def _rmse(errors: np.ndarray) -> dict[str, float]:
    axes = np.sqrt(np.mean(errors ** 2, axis=0))
    return {"x": round(float(axes[0]), 5), "y": round(float(axes[1]), 5),
            "z": round(float(axes[2]), 5),
            "total": round(float(np.sqrt(np.mean((errors ** 2).sum(axis=1)))), 5),
            "points": len(errors)}


def _names(status: dict[str, str], which: str) -> str:
    return ", ".join(k for k, v in status.items() if v == which) or "none"
