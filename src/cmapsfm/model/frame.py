"""Which way is up in a model: the frame the page draws it in and the site plan looks down,
and the model's points and cameras as the arrays it is found from.

A monocular model has no gravity; the cameras and the points say where up is (see
:func:`frame_of`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Frame:
    """A right-handed view basis: ``right`` and ``forward`` span the ground, ``up`` is up."""

    right: np.ndarray
    forward: np.ndarray
    up: np.ndarray


def frame_of(points: np.ndarray, centres: np.ndarray, camera_ups: np.ndarray) -> Frame:
    """A view basis for a scene. Cameras spread over a plane (a ring, a lawnmower survey): up
    is that plane's normal; cameras along a line or bunched (a transect, a few views): up is
    the normal of the points' flattest direction (the sea floor, a wall, a facade). Either
    points from the scene towards the cameras when they stand off it (a survey looks down at
    its floor), else along the cameras' mean up. Cameras held upright walking past a wall (their
    ups agree, across the line they walk and the wall's normal) set up themselves, so a facade
    stands upright in the view from the side. ``right`` is the points' widest direction across
    up.

    Parameters
    ----------
    points : ndarray, shape (N, 3), float; without points (N = 0) the cameras' centres stand
        for them
    centres : ndarray, shape (M, 3), float; the cameras' centres; N + M >= 1
    camera_ups : ndarray, shape (M, 3), float; each camera's up vector in world coordinates
    """
    points = np.asarray(points, float)
    centres = np.asarray(centres, float).reshape(-1, 3)
    if points.ndim == 2 and points.shape[1] == 3 and not len(points):
        points = centres
    if points.ndim != 2 or points.shape[1] != 3 or not len(points):
        raise ValueError(f"points must be (N, 3) with N >= 1, got {points.shape}")
    ups = np.asarray(camera_ups, float).reshape(-1, 3)
    mean_up = ups.sum(axis=0)
    spread, axes = np.linalg.svd(centres - centres.mean(axis=0), full_matrices=False)[1:] \
        if len(centres) >= 3 else (np.zeros(3), np.eye(3))
    # The normal of the points' flattest direction (the floor, the wall), once.
    flattest = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)[2][2] \
        if len(points) >= 3 else None
    upright = _upright(ups, axes[0] if spread[0] > 0 else None, flattest)
    if spread[0] > 0 and spread[1] > 0.3 * spread[0]:
        up = axes[2]
    elif upright is not None:
        up = upright
    elif flattest is not None:
        up = flattest
    else:
        up = mean_up if np.linalg.norm(mean_up) > 1e-9 else np.array([0.0, 0.0, 1.0])
    offset = (centres.mean(axis=0) - points.mean(axis=0)) @ up if len(centres) else 0.0
    scale = np.ptp(points @ up) if len(points) >= 2 else 0.0
    if upright is None and (offset < 0 if abs(offset) > 0.1 * scale else up @ mean_up < 0):
        up = -up
    up = up / np.linalg.norm(up)
    flat = points - points.mean(axis=0)
    flat = flat - np.outer(flat @ up, up)
    if len(flat) >= 2 and np.linalg.norm(flat) > 1e-12:
        right = np.linalg.svd(flat, full_matrices=False)[2][0]
    else:
        right = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    right = right - (right @ up) * up
    right /= np.linalg.norm(right)
    return Frame(right=right, forward=np.cross(up, right), up=up)


def _upright(ups: np.ndarray, line: np.ndarray | None,
             normal: np.ndarray | None) -> np.ndarray | None:
    """The cameras' shared up, when they were held upright walking past a wall: their ups
    agree, and lie across both the line they walk and the wall's normal. (A transect over a
    floor holds image-up along the line it swims.) ``None`` otherwise."""
    if line is None or normal is None or len(ups) < 3:
        return None
    unit = ups / np.maximum(np.linalg.norm(ups, axis=1, keepdims=True), 1e-12)
    mean = unit.mean(axis=0)
    if np.linalg.norm(mean) < 0.8:
        return None
    mean /= np.linalg.norm(mean)
    return mean if abs(mean @ line) < 0.5 and abs(mean @ normal) < 0.5 else None


def camera_axes(rec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(centres, forwards, ups)`` of a pycolmap ``Reconstruction``'s posed images, each
    (M, 3) in world coordinates (up: the direction image rows grow against)."""
    centres, forwards, ups = [], [], []
    for image in rec.images.values():
        if not image.has_pose:
            continue
        pose = image.cam_from_world()
        r = np.asarray(pose.rotation.matrix())
        centres.append(-r.T @ np.asarray(pose.translation))
        forwards.append(r.T @ np.array([0.0, 0.0, 1.0]))
        ups.append(r.T @ np.array([0.0, -1.0, 0.0]))
    return tuple(np.array(a, float).reshape(-1, 3) for a in (centres, forwards, ups))


def points_of(rec) -> tuple[np.ndarray, np.ndarray]:
    """``(xyz, rgb)`` of a pycolmap ``Reconstruction``'s 3D points: (N, 3) float and (N, 3)
    uint8, in one order."""
    ids = list(rec.points3D)
    return (np.array([rec.points3D[i].xyz for i in ids], float).reshape(-1, 3),
            np.array([rec.points3D[i].color for i in ids], np.uint8).reshape(-1, 3))


def plan_frame(rec) -> Frame:
    """The site plan's axes of a pycolmap ``Reconstruction``: :func:`frame_of` its points and
    posed cameras (``ortho``'s rasters and ``export``'s LAS clouds share it, so they overlay)."""
    centres, _, ups = camera_axes(rec)
    return frame_of(points_of(rec)[0], centres, ups)
