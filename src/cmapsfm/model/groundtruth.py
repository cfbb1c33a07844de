"""Ground-truth cameras and the accuracy of a model against them.

Formats (``--gt PATH``): a COLMAP model folder (binary or text), the ``truth/`` folder of
``cmapsfm simulate`` (its ``sparse/`` model), a folder of Strecha ``.camera``
files (``<image>.camera``: K, distortion, R camera-to-world, centre C, size), or a Middlebury
``*_par.txt`` (``name k11..k33 r11..r33 t1 t2 t3`` with P = K[R|t], world to camera).
The model is aligned to the truth by a similarity transform fitted to the camera centres
(Umeyama), then centre errors (ground-truth units and as a fraction of the scene size) and
rotation errors (degrees) are measured per registered image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.colmap import pycolmap
from ..core.errors import InputError
from ..core.workspace import TruthPaths


@dataclass(frozen=True)
class Pose:
    """World-to-camera rotation ``R`` (3x3) and camera centre ``C`` (3,) in world units."""

    R: np.ndarray
    C: np.ndarray


def load_ground_truth(path: str | Path) -> dict[str, Pose]:
    """Poses by image name from any of the supported formats (see the module docstring)."""
    path = Path(path)
    if path.is_file() and path.name.endswith("_par.txt"):
        return _middlebury(path)
    if path.is_dir() and TruthPaths(path).is_truth:
        return _colmap(TruthPaths(path).sparse_dir)
    if path.is_dir() and any(path.glob("*.camera")):
        return _strecha(path)
    if path.is_dir() and ((path / "images.bin").exists() or (path / "images.txt").exists()):
        return _colmap(path)
    raise InputError("not a ground truth: expected a COLMAP model folder, a simulation's "
                     "truth/ folder, a folder of .camera files or a Middlebury *_par.txt", path)


def _strecha(folder: Path) -> dict[str, Pose]:
    poses = {}
    for f in sorted(folder.glob("*.camera")):
        try:
            rows = [[float(v) for v in ln.split()] for ln in f.read_text().splitlines()
                    if ln.strip()]
            cam_to_world, centre = np.array(rows[4:7]).reshape(3, 3), np.array(rows[7][:3])
        except (ValueError, IndexError):
            raise InputError("not a Strecha .camera file (K, distortion, R, C, size)", f) from None
        poses[f.name[: -len(".camera")]] = Pose(R=cam_to_world.T, C=centre)
    return poses


def _middlebury(path: Path) -> dict[str, Pose]:
    poses = {}
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()[1:]
    except OSError as err:
        raise InputError(f"cannot read: {err.strerror}", path) from None
    for line in lines:
        parts = line.split()
        if len(parts) != 22:
            continue
        try:
            values = np.array(parts[1:], dtype=float)
        except ValueError:
            raise InputError(f"not a number in Middlebury parameter line {parts[0]!r}",
                             path) from None
        rot, t = values[9:18].reshape(3, 3), values[18:21]
        poses[parts[0]] = Pose(R=rot, C=-rot.T @ t)
    if not poses:
        raise InputError("no 'name k(9) r(9) t(3)' lines in Middlebury parameter file", path)
    return poses


def _colmap(folder: Path) -> dict[str, Pose]:
    try:
        model = pycolmap.Reconstruction(str(folder))
    except (ValueError, RuntimeError, OSError) as err:
        reason = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        raise InputError(f"not a readable COLMAP model ({reason})", folder) from None
    return {im.name: Pose(R=np.asarray(im.cam_from_world().rotation.matrix()),
                          C=np.asarray(im.projection_center()))
            for im in model.images.values() if im.has_pose}


def model_poses(model) -> dict[str, Pose]:
    """Poses of the registered images of a pycolmap reconstruction."""
    return {im.name: Pose(R=np.asarray(im.cam_from_world().rotation.matrix()),
                          C=np.asarray(im.projection_center()))
            for im in model.images.values() if im.has_pose}


def similarity(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None
               ) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, R, t)`` minimising ``|s R src + t - dst|`` (Umeyama 1991), each point's squared
    distance weighted by ``weights`` (default: all alike); points as rows."""
    if len(src) < 3:
        raise ValueError("a similarity needs at least 3 points")
    w = np.full(len(src), 1.0 / len(src)) if weights is None \
        else np.asarray(weights, float) / np.sum(weights)
    ms, md = w @ src, w @ dst
    u, sig, vt = np.linalg.svd(((dst - md) * w[:, None]).T @ (src - ms))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = np.trace(np.diag(sig) @ d) / (w @ ((src - ms) ** 2).sum(1))
    return float(scale), rot, md - scale * rot @ ms


def accuracy(model, truth: dict[str, Pose]) -> dict:
    """Centre and rotation errors of ``model`` against ``truth`` after alignment."""
    est = model_poses(model)
    names = sorted(set(est) & set(truth))
    if len(names) < 3:
        return {"evaluated_images": len(names)}
    a = np.array([est[n].C for n in names])
    b = np.array([truth[n].C for n in names])
    s, rot, t = similarity(a, b)
    centre_err = np.linalg.norm((s * (rot @ a.T)).T + t - b, axis=1)
    # world_est = rot^T (world_gt) ... so R_est aligned to the truth's world is R_est @ rot^T.
    angles = []
    for n in names:
        rel = est[n].R @ rot.T @ truth[n].R.T
        angles.append(np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0))))
    size = float(np.ptp(np.array([p.C for p in truth.values()]), axis=0).max())
    return {"evaluated_images": len(names), "scene_size": round(size, 4),
            "centre_error_median": round(float(np.median(centre_err)), 4),
            "centre_error_max": round(float(centre_err.max()), 4),
            "centre_error_median_fraction": round(float(np.median(centre_err)) / size, 5),
            "centre_error_max_fraction": round(float(centre_err.max()) / size, 5),
            "rotation_error_median_deg": round(float(np.median(angles)), 3),
            "rotation_error_max_deg": round(float(np.max(angles)), 3)}
