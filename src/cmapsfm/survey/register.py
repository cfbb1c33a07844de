"""One survey's model moved into another's frame: by the control points both were fitted to,
by the markers both saw, or by their own features.

- **Control points**: two models that ``scale --gcp`` put into the control points' frame
  are in one frame already (the identity).
- **Markers**: each marker's four corners, triangulated in both models
  (:func:`cmapsfm.survey.markers.marker_corners`), are the correspondences.
- **Features**: each model's 3D points carry the SIFT descriptor of one of their
  observations (read from the database, in up to :data:`MAX_IMAGES` registered images spread
  over the survey); each point of the second survey is matched to its nearest in the first's
  by the ratio test, and the 3D-3D pairs are the correspondences.

A similarity is fitted to the correspondences by RANSAC (minimal samples of three) and refined
on its inliers by least squares; what the fit leaves (too few inliers, or inliers that come
from fewer than three markers) is a clear no (:class:`TooFewMatchesError`): two different sites
have nothing in common to fit. The clouds then refine it (:func:`refine`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.colmap import pycolmap
from ..core.errors import TooFewMatchesError, WorkspaceError
from ..core.executor import Executor
from ..core.similarity import Similarity
from ..model.groundtruth import similarity
from .markers import marker_corners

#: Registered images whose points and descriptors a survey brings to the feature match.
MAX_IMAGES = 120
#: Lowe's ratio: a point matches its nearest neighbour only if the second is this much farther.
RATIO = 0.8
#: RANSAC: samples drawn, and an inlier's distance in the first survey's ground sampling
#: distances.
RANSAC_SAMPLES, INLIER_GSD = 4000, 4.0
#: The clouds' ICP: a point per this many ground pixels, matched within this many.
ICP_VOXEL_GSD, ICP_REACH_GSD = 2.0, 10.0
#: Least share of the second cloud's points the ICP finds on the first's surface (within a
#: third of its reach): below it the surfaces do not meet, whatever the correspondences said.
MIN_FITNESS = 0.2
#: Fewest inliers a feature registration stands on; fewest markers one stands on.
MIN_FEATURE_INLIERS, MIN_MARKERS = 30, 3


@dataclass
class Registration:
    """``move`` takes the second survey's model coordinates into the first's; ``rms`` is the
    inliers' residual in the first's units, ``used`` of ``candidates`` correspondences."""

    move: Similarity
    method: str
    candidates: int
    used: int
    rms: float
    markers: list[int] | None = None
    refined: dict | None = None  # what the clouds' ICP added: degrees, translation, fitness

    def summary(self, gsd: float) -> dict:
        out = {"method": self.method, "candidates": self.candidates, "used": self.used,
               "rms": self.rms, "rms_gsd": self.rms / gsd, "similarity": self.move.record()}
        if self.markers is not None:
            out["markers"] = self.markers
        if self.refined is not None:
            out["refined"] = self.refined
        return out


def identity(count: int, shift: np.ndarray) -> Registration:
    """Both models in the control points' frame already, each less its own origin there:
    the second moved by ``shift``, its origin less the first's."""
    return Registration(Similarity(1.0, np.eye(3), np.asarray(shift, float)), "control points",
                        count, count, 0.0)


def by_markers(rec_b, images_b: Path, rec_a, images_a: Path, dictionary: str, gsd: float,
               executor: Executor | None = None) -> Registration:
    """Fit on the corners of the markers both models triangulated (see the module docstring).

    Raises
    ------
    TooFewMatchesError
        Fewer than :data:`MIN_MARKERS` markers seen in both, or their corners agree on no
        similarity over that many.
    """
    a = marker_corners(rec_a, images_a, dictionary, executor)
    b = marker_corners(rec_b, images_b, dictionary, executor)
    shared = sorted(m for m in set(a) & set(b)
                    if np.isfinite(a[m]["corners"]).all() and np.isfinite(b[m]["corners"]).all())
    if len(shared) < MIN_MARKERS:
        raise TooFewMatchesError(f"{len(shared)} marker(s) of {dictionary} triangulated in "
                                 f"both surveys (first: {len(a)}, second: {len(b)}), need "
                                 f"{MIN_MARKERS}; without --markers the surveys' features "
                                 "are matched instead")
    src = np.concatenate([b[m]["corners"] for m in shared])
    dst = np.concatenate([a[m]["corners"] for m in shared])
    move, inliers = ransac_similarity(src, dst, INLIER_GSD * gsd,
                                      np.random.default_rng(0))
    agreeing = sorted({shared[k // 4] for k in np.flatnonzero(inliers)})
    if len(agreeing) < MIN_MARKERS:
        raise TooFewMatchesError(
            f"the markers of the two surveys do not lie alike: at most {len(agreeing)} of the "
            f"{len(shared)} both saw ({_ids(shared)}) fit one similarity within "
            f"{INLIER_GSD:g} ground pixels; are they of the same site?")
    return Registration(move, "markers", len(src), int(inliers.sum()),
                        _rms(move, src[inliers], dst[inliers]), agreeing)


def by_features(rec_b, database_b: Path, rec_a, database_a: Path, gsd: float
                ) -> Registration:
    """Fit on the 3D points whose descriptors match (see the module docstring).

    Raises
    ------
    TooFewMatchesError
        Fewer than :data:`MIN_FEATURE_INLIERS` matched points agree on a similarity.
    """
    xyz_a, desc_a = point_descriptors(rec_a, database_a)
    xyz_b, desc_b = point_descriptors(rec_b, database_b)
    src, dst = match_points(xyz_b, desc_b, xyz_a, desc_a)
    if len(src) < MIN_FEATURE_INLIERS:
        raise TooFewMatchesError(f"{len(src)} points of the second survey match the first's "
                                 f"by their features, need {MIN_FEATURE_INLIERS}: the surveys "
                                 "share no ground; are they of the same site?")
    move, inliers = ransac_similarity(src, dst, INLIER_GSD * gsd, np.random.default_rng(0))
    if inliers.sum() < MIN_FEATURE_INLIERS:
        raise TooFewMatchesError(
            f"{int(inliers.sum())} of {len(src)} matched points agree on one similarity "
            f"within {INLIER_GSD:g} ground pixels, need {MIN_FEATURE_INLIERS}: the surveys "
            "share no ground; are they of the same site?")
    return Registration(move, "features", len(src), int(inliers.sum()),
                        _rms(move, src[inliers], dst[inliers]))


def refine(reg: Registration, xyz_b: np.ndarray, xyz_a: np.ndarray, gsd: float
           ) -> Registration:
    """``reg`` followed by the rigid motion that lays the second cloud (``xyz_b``, its own
    model's coordinates) onto the first's surface: Open3D's point-to-plane ICP with a Tukey
    loss, so that ground that changed pulls little, over clouds thinned to a point per
    :data:`ICP_VOXEL_GSD` ground pixels, within :data:`ICP_REACH_GSD` and then a third of
    that. What sparse correspondences leave (a marker triangle's tilt) the surfaces fix.

    Raises
    ------
    TooFewMatchesError
        Less than :data:`MIN_FITNESS` of the second cloud lies on the first's surface: the
        correspondences agreed on a patch (a texture seen at two sites), not on the ground.
    """
    import open3d as o3d

    def cloud(xyz: np.ndarray):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)).voxel_down_sample(
            ICP_VOXEL_GSD * gsd)

    first, second = cloud(xyz_a), cloud(reg.move.points(xyz_b))
    if len(first.points) < 100 or len(second.points) < 100:
        return reg
    first.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=10 * gsd, max_nn=30))
    icp = o3d.pipelines.registration
    motion, fitness = np.eye(4), 0.0
    for reach in (ICP_REACH_GSD * gsd, ICP_REACH_GSD * gsd / 3):
        fit = icp.registration_icp(second, first, reach, motion,
                                   icp.TransformationEstimationPointToPlane(
                                       icp.TukeyLoss(k=reach / 2)))
        motion, fitness = np.asarray(fit.transformation), float(fit.fitness)
    if fitness < MIN_FITNESS:
        raise TooFewMatchesError(
            f"once registered ({reg.method}, {reg.used} of {reg.candidates}), "
            f"{100 * fitness:.1f}% of the second survey's ground lies within "
            f"{ICP_REACH_GSD / 3:.3g} ground pixels of the first's, need "
            f"{100 * MIN_FITNESS:g}%: are they of the same site?")
    rotation, translation = motion[:3, :3], motion[:3, 3]
    move = Similarity(reg.move.scale, rotation @ reg.move.rotation,
                      rotation @ reg.move.translation + translation)
    angle = float(np.degrees(np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1, 1))))
    return replace(reg, move=move, refined={"degrees": angle,
                                            "translation": translation.tolist(),
                                            "fitness": fitness})


def point_descriptors(rec, database: Path) -> tuple[np.ndarray, np.ndarray]:
    """The model's points seen in up to :data:`MAX_IMAGES` registered images (spread evenly
    in name order: along the path), each with the descriptor of its first observation there:
    ``(N, 3)`` float64 and ``(N, 128)`` float32.

    Raises
    ------
    WorkspaceError
        The database is missing, or does not hold the model's keypoints.
    """
    if not database.exists():
        raise WorkspaceError("no database beside the model", database)
    images = sorted((rec.image(i) for i in rec.reg_image_ids()), key=lambda im: im.name)
    pick = np.unique(np.linspace(0, len(images) - 1, min(MAX_IMAGES, len(images)))
                     .round().astype(int))
    seen: dict[int, np.ndarray] = {}
    with pycolmap.Database.open(str(database)) as db:
        for image in (images[k] for k in pick):
            descriptors = np.asarray(db.read_descriptors(image.image_id).data)
            if len(descriptors) != len(image.points2D):
                raise WorkspaceError(f"the database's features of {image.name} are not the "
                                     "model's: reconstruct again", database)
            for k, p in enumerate(image.points2D):
                if p.has_point3D() and p.point3D_id not in seen:
                    seen[p.point3D_id] = descriptors[k]
    ids = sorted(seen)
    if not ids:
        return np.zeros((0, 3)), np.zeros((0, 128), np.float32)
    return (np.array([rec.point3D(i).xyz for i in ids]),
            np.stack([seen[i] for i in ids]).astype(np.float32))


def match_points(xyz_b: np.ndarray, desc_b: np.ndarray, xyz_a: np.ndarray,
                 desc_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 3D pairs ``(B points, A points)`` whose descriptors pass the ratio test (a KD-tree
    search over A's descriptors)."""
    import cv2

    if len(desc_a) < 2 or not len(desc_b):
        return np.zeros((0, 3)), np.zeros((0, 3))
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    pairs = [m for m in flann.knnMatch(desc_b, desc_a, k=2)
             if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
    return (xyz_b[[m[0].queryIdx for m in pairs]], xyz_a[[m[0].trainIdx for m in pairs]])


def ransac_similarity(src: np.ndarray, dst: np.ndarray, threshold: float,
                      rng: np.random.Generator) -> tuple[Similarity, np.ndarray]:
    """The similarity taking most of ``src`` within ``threshold`` of ``dst`` (``(N, 3)``
    each, N >= 3), refitted on its inliers; and the inliers' mask."""
    n = len(src)
    best = np.zeros(n, bool)
    for _ in range(RANSAC_SAMPLES if n > 3 else 1):
        sample = rng.choice(n, 3, replace=False)
        if _degenerate(src[sample]) or _degenerate(dst[sample]):
            continue
        move = Similarity(*similarity(src[sample], dst[sample]))
        inliers = np.linalg.norm(move.points(src) - dst, axis=1) < threshold
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < 3:
        return Similarity(1.0), best
    for _ in range(3):  # refit on the inliers, then take the inliers of the refit
        move = Similarity(*similarity(src[best], dst[best]))
        inliers = np.linalg.norm(move.points(src) - dst, axis=1) < threshold
        if inliers.sum() < 3:
            break
        best = inliers
    return move, best


def _degenerate(points: np.ndarray) -> bool:
    """Three points too near a line to fix a rotation."""
    a, b, c = points
    area = np.linalg.norm(np.cross(b - a, c - a))
    side = max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(c - b))
    return not side > 0 or area < 0.05 * side * side


def _rms(move: Similarity, src: np.ndarray, dst: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((move.points(src) - dst) ** 2, axis=1))))


def _ids(ids: list[int]) -> str:
    return ", ".join(map(str, ids[:8])) + (", ..." if len(ids) > 8 else "")
