"""How strict COLMAP's incremental mapper is when it registers an image: its defaults, or the
lower thresholds of the repairs that map again (``relaxed``, and ``bridge`` on a break's
neighbourhood)."""

from __future__ import annotations

#: Registration thresholds of the relaxed mappings (COLMAP's defaults in the comments).
#: The initial pair keeps COLMAP's 100 inliers: lowering it let a weak pair start a model
#: whose cameras collapsed onto one point.
RELAXED = {
    "abs_pose_min_num_inliers": 15,     # 30
    "abs_pose_min_inlier_ratio": 0.1,   # 0.25
    "min_num_matches": 10,              # 15
}


def relax(options) -> None:
    """Set :data:`RELAXED` on ``options`` (``pycolmap.IncrementalPipelineOptions``), each
    key where pycolmap keeps it (the mapper's own options or the pipeline's)."""
    for key, value in RELAXED.items():
        setattr(options.mapper if hasattr(options.mapper, key) else options, key, value)
