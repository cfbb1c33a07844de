"""Three-view rigidity of consecutive frames: would it tell the moving clip from real sets?

    python benchmarks/three_view.py [--datasets samples strecha_fountain-P11 ...]
        [--triplets 6] [--rows results/three_view.jsonl]

For each run of three consecutive frames (a, b, c), with the race's full-size features
(SIFT at 1024 px, first octave -1, the originals) and COLMAP's two-view verification of a-b,
b-c and a-c:

- "tracks": the keypoints of b verified to both a and c, per a-b inlier (a rigid scene's
  features are found again in a third view);
- "PnP": the share of those tracks that a pose of b, found by PnP (OpenCV, RANSAC at 2 px)
  from the points the a-c pair triangulates, reprojects within 2 px (one rigid structure
  for all three views).

The moving clip (``hopeless.py --clip moving``: something bending as it swims past a still
camera) is the set a no inside the race would have to catch; a rule on either figure is
usable only where the clip's range lies apart from every real set's.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np
import results
from bench_inputs import each_dataset
from hopeless import clip

from cmapsfm.image.imageio import read_image, scan_images, sequence_order
from cmapsfm.image.sift import (
    Features,
    extractor,
    guessed_focal,
    match,
    resize_long_side,
    verified_matches,
)

DEFAULT = ["samples", "strecha_fountain-P11", "opensfm_lund", "middlebury_dinoSparseRing"]
SIZE = 1024  # the race's full size (SelectOptions.max_size)
PIXELS = 2.0  # PnP's reprojection threshold at SIZE


def features(path: Path) -> tuple[Features, tuple[int, int]]:
    gray = cv2.cvtColor(resize_long_side(read_image(path), SIZE), cv2.COLOR_RGB2GRAY)
    return extractor(first_octave=-1).extract(gray), (gray.shape[1], gray.shape[0])


def verified(a, b) -> np.ndarray:
    (fa, sa), (fb, sb) = a, b
    return verified_matches(fa, fb, match(fa, fb), sa, sb)


def triplet(a, b, c) -> tuple[float, float] | None:
    """(tracks per a-b inlier, PnP inlier share) of one triplet; ``None`` when a-b or the
    tracks are too few to say (under 20)."""
    ab, bc = verified(a, b), verified(b, c)
    to_a = {int(j): int(i) for i, j in ab}
    tracks = np.array([(to_a[int(j)], int(j), int(k)) for j, k in bc if int(j) in to_a])
    if len(ab) < 20 or len(tracks) < 20:
        return None
    w, h = a[1]
    f = guessed_focal(w, h)
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    xa, xb, xc = a[0].xy[tracks[:, 0]], b[0].xy[tracks[:, 1]], c[0].xy[tracks[:, 2]]
    share = len(tracks) / len(ab)
    E, mask = cv2.findEssentialMat(xa, xc, K, cv2.RANSAC, 0.999, 1.0)
    if E is None:
        return share, 0.0
    _, R, t, posed = cv2.recoverPose(E[:3], xa, xc, K, mask=mask.copy())
    X = cv2.triangulatePoints(K @ np.eye(3, 4), K @ np.hstack([R, t]), xa.T, xc.T)
    X = (X[:3] / X[3]).T
    kept = (X[:, 2] > 0) & ((R @ X.T + t).T[:, 2] > 0) & (posed.ravel() > 0)
    if kept.sum() < 12:
        return share, 0.0
    _, _, _, inliers = cv2.solvePnPRansac(X[kept], xb[kept], K, None,
                                          reprojectionError=PIXELS, iterationsCount=500,
                                          confidence=0.999)
    return share, 0.0 if inliers is None else len(inliers) / int(kept.sum())


def row(label: str, images: Path, count: int, rows: Path) -> None:
    names = sequence_order(scan_images(images).names, None)[:count + 2]
    feats = [features(images / n) for n in names]
    found = [t for t in (triplet(*feats[i:i + 3]) for i in range(len(feats) - 2)) if t]
    tracks, pnp = ([t[k] for t in found] for k in (0, 1))
    text = (f"{min(tracks):.2f}-{max(tracks):.2f}{min(pnp):>10.2f}-{max(pnp):.2f}"
            if found else f"{'-':>9}{'-':>14}")
    print(f"{label:<30}{len(found):>3}/{len(names) - 2:<5}{text}", flush=True)
    results.append(rows, {"set": label, "triplets": len(names) - 2, "measured": len(found),
                          "tracks_per_inlier": [round(v, 3) for v in tracks],
                          "pnp_inliers": [round(v, 3) for v in pnp], "size": SIZE})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=DEFAULT)
    parser.add_argument("--triplets", type=int, default=6)
    parser.add_argument("--rows", type=Path, default=results.path_of("three_view"))
    args = parser.parse_args()
    print(f"{'set':<30}{'triplets':<9}{'tracks':<12}{'PnP inliers'}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        row("moving clip", clip("moving", Path(tmp) / "moving" / "images"), 10, args.rows)
        for name, images, _ in each_dataset(args.datasets, args.triplets + 2):
            row(name, images, args.triplets, args.rows)


if __name__ == "__main__":
    main()
