"""Typed options for every stage, and how a config file, the environment and flags override them.

Precedence, lowest first: the dataclass defaults, the config file (TOML or YAML, one table per
stage), environment variables ``CMAPSFM_<STAGE>_<KEY>`` and command-line flags. Unknown stages
or keys and values of the wrong type are :class:`~cmapsfm.core.errors.OptionsError`. The
resolved options are saved beside the outputs (``Workspace.options_path``). The CLI makes every
command's flags from these dataclasses, so a field added here is a flag, a config key and an
environment variable at once.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

from .errors import OptionsError


def option(default: Any, help: str, *, flag: str | None = None, short: str | None = None,
           nargs: int = 1) -> Any:
    """A dataclass field with its documentation in metadata: the CLI makes its flag from it
    (``--name-with-dashes``, or ``flag``; ``short`` adds a one-letter alias; a string flag of
    ``nargs`` words joins them with spaces, the config file's and environment's form)."""
    return field(default=default, metadata={"help": help, "flag": flag, "short": short,
                                            "nargs": nargs})


@dataclass(frozen=True)
class EnhanceOptions:
    """Options of ``enhance``: per-channel RGB stretch, then CLAHE (method.md §1)."""

    stretch: Literal["minmax", "percentile"] = option(
        "minmax", "RGB stretch range: the channel's min/max (the paper) or percentiles."
    )
    low_percentile: float = option(0.5, "Lower clip percentile for --stretch percentile.")
    high_percentile: float = option(99.5, "Upper clip percentile for --stretch percentile.")
    clahe_clip_limit: float = option(2.0, "CLAHE clip limit (the paper: 2).")
    clahe_tiles: int = option(4, "CLAHE tile grid, N x N (the paper: 4).")
    clahe_space: Literal["lab", "channels"] = option(
        "lab", "CLAHE on the L channel of Lab (keeps hues) or on each channel."
    )
    jpeg_quality: int = option(95, "Quality of JPEG outputs (1-100).")

    def __post_init__(self) -> None:
        _check(0 <= self.low_percentile < self.high_percentile <= 100,
               "enhance.low_percentile/high_percentile must satisfy 0 <= low < high <= 100")
        _check(self.clahe_clip_limit > 0, "enhance.clahe_clip_limit must be > 0")
        _check(1 <= self.clahe_tiles <= 64, "enhance.clahe_tiles must be in 1..64")
        _check(1 <= self.jpeg_quality <= 100, "enhance.jpeg_quality must be in 1..100")


@dataclass(frozen=True)
class InputOptions:
    """How every command that reads the input images treats a bad one."""

    on_error: Literal["fail", "skip"] = option(
        "fail", "On an unreadable, corrupt or unsupported image: stop with an error naming it "
        "(exit 3), or name it in a warning, go on without it, and still exit 3 at the end.")


@dataclass(frozen=True)
class FramesOptions:
    """Options of ``frames``: keyframes of a video, chosen in one streaming pass."""

    step: int = option(1, "Look at every Nth frame only (the others are skipped undecoded "
                          "where the codec allows).")
    min_motion: float = option(
        0.05, "A frame becomes a keyframe once its tracked features moved this fraction of "
        "the image's long side since the last keyframe (median); less is a near-duplicate.")
    min_overlap: float = option(
        0.5, "Keep consecutive keyframes sharing at least this fraction of tracked features: "
        "before the share falls below it, the last frame above it is kept.")
    blur_ratio: float = option(
        0.6, "A frame whose sharpness (variance of the Laplacian) is below this fraction of "
        "the median of its neighbours' is blurred and dropped.")
    blur_window: int = option(8, "Frames on each side a frame's sharpness is compared with.")
    blank_std: float = option(3.0, "A frame whose gray levels spread less than this standard "
                                   "deviation (0-255) is black or blank and dropped.")
    analysis_size: int = option(640, "Long side frames are analysed at (tracking, blur).")
    format: Literal["jpg", "png"] = option("jpg", "Keyframes as JPEG (--jpeg-quality) or "
                                                  "lossless PNG.", flag="--frame-format")
    jpeg_quality: int = option(95, "Quality of JPEG keyframes (1-100).")

    def __post_init__(self) -> None:
        _check(self.step >= 1, "frames.step must be >= 1")
        _check(0 <= self.min_motion < 1, "frames.min_motion must be in [0, 1)")
        _check(0 <= self.min_overlap < 1, "frames.min_overlap must be in [0, 1)")
        _check(0 <= self.blur_ratio < 1, "frames.blur_ratio must be in [0, 1)")
        _check(1 <= self.blur_window <= 100, "frames.blur_window must be in 1..100")
        _check(self.blank_std >= 0, "frames.blank_std must be >= 0")
        _check(self.analysis_size >= 64, "frames.analysis_size must be >= 64")
        _check(1 <= self.jpeg_quality <= 100, "frames.jpeg_quality must be in 1..100")


@dataclass(frozen=True)
class ColormapOptions:
    """Options of ``colormap apply``."""

    maps: str = option("all", "Comma-separated colormap names, or 'all' (the 22).")
    source: Literal["enhanced", "original"] = option(
        "enhanced", "Colormap the enhanced images (the method) or the originals."
    )
    jpeg_quality: int = option(95, "Quality of JPEG outputs (1-100).")

    def __post_init__(self) -> None:
        _check(1 <= self.jpeg_quality <= 100, "colormap.jpeg_quality must be in 1..100")


@dataclass(frozen=True)
class FeatureOptions:
    """How densely SIFT detects: the same for the tournament and the reconstruction, so the
    tournament judges the features the model will get."""

    min_features: int = option(
        2000, "An image with fewer keypoints is detected again with half the peak threshold, "
        "down to --min-peak-threshold (OpenSfM's feature_min_frames); 0 turns this off.")
    peak_threshold: float = option(0.02 / 3, "SIFT's peak threshold to start from (COLMAP's).")
    min_peak_threshold: float = option(
        0.0067 / 16, "The lowest peak threshold adaptation goes to (4 halvings; below it the "
        "count saturates on sensor noise).")
    dsp: bool = option(False, "Domain-size pooling (COLMAP's; about 4x slower extraction).")
    affine_shape: bool = option(False, "Estimate affine keypoint shapes (COLMAP's option).")

    def __post_init__(self) -> None:
        _check(self.min_features >= 0, "features.min_features must be >= 0")
        _check(0 < self.min_peak_threshold <= self.peak_threshold,
               "features.min_peak_threshold must be in (0, peak_threshold]")


@dataclass(frozen=True)
class SelectOptions:
    """Options of ``select-colormap``: the elimination tournament (method.md §3)."""

    candidates: str = option(
        "all", "Comma-separated candidates: colormap names, 'enhanced' (no colormap), "
        "'original' (no processing); 'all' is the 22 maps plus both.")
    seed: int = option(0, "Random seed of the first tournament; the same seed gives the same "
                          "result.")
    schedule: Literal["race", "paper"] = option(
        "race", "race: every survivor scored on the same growing set of pairs, one dropped only "
        "when it trails the leader with confidence over at least --min-pairs pairs; paper: drop "
        "--drop worst totals every round (the paper's Algorithm 1).")
    drop: int = option(1, "paper: candidates dropped per round (the worst totals).")
    keep: int = option(1, "Stop when this many remain (1 ranks every candidate).")
    min_pairs: int = option(8, "race: no candidate is dropped before it has played this many "
                               "pairs beside the leader.")
    max_rounds: int = option(24, "race: most pairs played; the survivors are then ranked by "
                                 "their totals over the same pairs.")
    confidence: float = option(2.5, "race: standard errors by which a candidate's mean "
                                    "log-ratio to the leader must stay below zero to drop it.")
    coarse_confidence: float = option(
        1.5, "race: standard errors a drop needs in the coarse rounds, which only filter (the "
        "originals are never dropped there).")
    coarse_margin: float = option(
        0.05, "race: a coarse round drops only a candidate whose mean log-ratio to the leader "
        "is, with --coarse-confidence, below minus this (0.05: about 5% fewer inliers): the "
        "best at full size can trail by a few percent at --coarse-size.")
    far_behind: float = option(
        0.3, "race: from the first run of pairs on, a candidate whose mean log-ratio to the "
        "leader is, with confidence, below minus this (0.3: about 26% fewer inliers) is dropped "
        "before --min-pairs; 0: never.")
    tolerance: float = option(0.02, "race: a tie, and the race stops, when over at least "
                                    "--min-pairs pairs every survivor's mean log-ratio to the "
                                    "leader is within this (about this fraction of inliers); "
                                    "0: never.")
    evidence_floor: int = option(
        30, "race: a pair counts between two candidates only if one of them verifies at least "
        "this many inliers on it (COLMAP's mapper needs 30 to register an image); fewer are "
        "the chance matches of views that do not overlap. 0: every pair counts.")
    coarse_size: int = option(512, "race: long side the first rounds are scored at, until "
                                   "--coarse-rounds of them link; the rounds after them may "
                                   "replay those pairs at --max-size (0: every round at "
                                   "--max-size).")
    coarse_rounds: int = option(
        8, "race: rounds that must link at --coarse-size before the rest are played at "
        "--max-size; at most --max-rounds minus --min-pairs are coarse, so the full-size "
        "rounds can still judge the originals.")
    tie_tracks: bool = option(
        True, "race: a tie is put to the tracks each tied candidate's verified matches make "
        "on the runs of consecutive frames the race played (seen in 3 or more frames, one "
        "keypoint in each: what triangulation keeps); another candidate takes it from the "
        "fixed order's pick (the originals, the enhanced images, the colormap that changes "
        "the fewest gray levels) only by more than --tie-margin.")
    tie_margin: float = option(
        0.02, "race: the log-ratio of tracks by which a tied candidate must beat the fixed "
        "order's pick to take the tie (0.02: about 2% more); on a few short runs, a few "
        "percent is noise.")
    run_length: int = option(3, "race: pairs are drawn in runs of this many consecutive pairs, "
                                "which share images and so features (1: each pair at random).")
    repeats: int = option(1, "Tournaments to run, with seeds seed, seed+1, ...; reports agreement.")
    max_size: int = option(1024, "Long side the images are downscaled to before enhancing.")
    score: Literal["inliers", "matches", "log-inliers", "weakest"] = option(
        "inliers", "A candidate's total over its pairs: the sum of verified inliers, of "
        "ratio-test matches (the paper), of log(1 + inliers) (weak links weigh more), or the "
        "10th percentile of inliers (the weakest links decide).")
    pairs: Literal["uniform", "hard"] = option(
        "uniform", "How rounds draw their pair: uniform at random (the paper), or alternating "
        "the hardest pairs (fewest inliers between the original images, from a first pass over "
        "all consecutive pairs) with random ones.")
    order: str = option(
        "", "Text file listing image names in sequence order, one per line (default: names in "
        "natural sort order).")
    max_features: int = option(8192, "Most SIFT features per image.")
    first_octave: int = option(
        0, "SIFT's first octave: 0 starts at the image's size, -1 (COLMAP's default) doubles it "
        "first (4x slower).")

    def __post_init__(self) -> None:
        _check(self.drop >= 1, "select.drop must be >= 1")
        _check(2 <= self.min_pairs <= self.max_rounds,
               "select.min_pairs must be >= 2 and <= select.max_rounds")
        _check(self.confidence >= 0, "select.confidence must be >= 0")
        _check(self.tolerance >= 0, "select.tolerance must be >= 0")
        _check(self.tie_margin >= 0, "select.tie_margin must be >= 0")
        _check(self.coarse_confidence >= 0, "select.coarse_confidence must be >= 0")
        _check(self.coarse_margin >= 0, "select.coarse_margin must be >= 0")
        _check(self.far_behind >= 0, "select.far_behind must be >= 0")
        _check(self.evidence_floor >= 0, "select.evidence_floor must be >= 0")
        _check(self.run_length >= 1, "select.run_length must be >= 1")
        _check(self.coarse_rounds >= 0, "select.coarse_rounds must be >= 0")
        _check(self.coarse_size == 0 or self.coarse_size >= 64,
               "select.coarse_size must be 0 or >= 64")
        _check(self.keep >= 1, "select.keep must be >= 1")
        _check(self.repeats >= 1, "select.repeats must be >= 1")
        _check(self.max_size >= 64, "select.max_size must be >= 64")
        _check(self.max_features >= 16, "select.max_features must be >= 16")
        _check(self.first_octave in (-1, 0, 1), "select.first_octave must be -1, 0 or 1")


@dataclass(frozen=True)
class ReconstructOptions:
    """Options of ``reconstruct``: features on the variant's pixels, the model from originals."""

    variant: str = option(
        "auto", "Pixels features are found on: 'auto' (select-colormap's winner, selecting first "
        "if needed), 'original', 'enhanced', a colormap name, or 'best-per-image' (each image "
        "from the candidate that links it best to its neighbours).")
    per_image_candidates: str = option(
        "original,enhanced,top1", "best-per-image: the variants each image chooses from "
        "(original, enhanced, colormap names, topN: the selection's best N colormaps).")
    matcher: Literal["auto", "exhaustive", "sequential", "spatial", "vocabtree"] = option(
        "auto", "Pairs to match: auto picks by the data (all pairs for small sets; GPS "
        "neighbours; else neighbours in name order when consecutive names match, plus loop "
        "closures by retrieval); or all pairs, neighbours in name order (video), EXIF GPS "
        "neighbours, or a vocabulary tree (--vocab-tree).")
    retrieval_images: int = option(
        25, "--matcher auto on ordered images: every --loop-period-th image is also matched "
        "with this many most similar images further along than --sequential-overlap (loop "
        "closures), found with --vocab-tree or a tree built from the set's own descriptors; "
        "0: none.")
    loop_period: int = option(
        10, "--matcher auto on ordered images: every this many images looks for loop "
        "closures (COLMAP's loop detection period).")
    exhaustive_max_images: int = option(
        40, "--matcher auto: sets of up to this many images are matched exhaustively.")
    sequential_overlap: int = option(
        10, "Sequential matcher: neighbours matched each side; --matcher auto: the window "
        "matched across a weak link, and +2**(N-1) the farthest step.")
    loop_detection: bool = option(
        False, "Sequential matcher: also find loop closures (needs --vocab-tree).")
    spatial_max_distance: float = option(
        100.0, "Spatial matcher: largest GPS distance between matched images, metres.")
    vocab_tree: str = option(
        "", "Vocabulary tree file for --matcher vocabtree, loop detection and auto's retrieval "
        "(never downloaded; auto builds one from the set's descriptors without it).")
    max_num_matches: int = option(32768, "Most matches per image pair.")
    mapper: Literal["auto", "incremental", "global", "clustered"] = option(
        "auto", "Incremental SfM (COLMAP), global SfM (GLOMAP), or clustered: the view graph "
        "cut into overlapping clusters of --cluster-size images, each mapped incrementally as "
        "a task on the executor (Dask workers too), then joined; auto: incremental, clustered "
        "past 5 x --cluster-size images.")
    global_ba_points: Literal["auto", "all", "covering"] = option(
        "auto", "incremental (the whole set's mapping, not a cluster's): the points each "
        "global bundle adjustment refines with the cameras; covering: first only those that "
        "add to their images' coverage, then the rest with the cameras held (COLMAP's "
        "ba_global_ignore_redundant_points3D); auto: covering from 1,000 images.")
    cluster_size: int = option(200, "clustered: most images a cluster is cut to.")
    cluster_overlap: int = option(
        30, "clustered: outside images each cluster takes (those linked into it most), "
        "for its model to be aligned with its neighbours'.")
    camera_model: str = option("SIMPLE_RADIAL", "COLMAP camera model of new cameras.")
    camera_mode: Literal["auto", "single", "per-folder", "per-image"] = option(
        "auto", "Cameras: one per group of images with the same size and EXIF make, model "
        "and focal length (frames of one video share one), one for all images, one per "
        "sub-folder, or one per image.")
    max_image_size: int = option(3200, "Long side features are extracted at (COLMAP's default).")
    max_features: int = option(8192, "Most SIFT features per image (COLMAP's default).")
    first_octave: int = option(-1, "SIFT's first octave (COLMAP's default -1 doubles the image).")
    min_model_size: int = option(10, "Smallest model kept, in registered images "
                                     "(lowered to half the images for small sets).")
    repair: Literal["auto", "off", "window", "bridge", "loops", "pooled", "relaxed", "merge",
                    "global", "restart"] = option(
        "auto", "When the model splits or leaves images out: auto tries merge, bridge, window, "
        "global, loops, pooled, relaxed, then restart; merge aligns the smaller models to the"
        " largest through shared images or cross matches and adjusts them together, without "
        "mapping again; bridge maps only the images near each break, with relaxed thresholds,"
        " and joins the models through them (a survey's repair); window matches the untried "
        "pairs near each break; global maps with the global mapper (GLOMAP), kept only if "
        "each image's rotations agree with its own pairs'; loops matches the images outside "
        "the largest model with those in it (each with its --retrieval-images most similar "
        "when all such pairs would outnumber those matched: loop closures far from the "
        "break) and maps again; pooled adds a second variant's"
        " keypoints to the break images and matches them again; relaxed maps again with lower"
        " registration thresholds; restart maps again from --restarts other seeds and keeps "
        "the best; a repair is kept only if it passes the repair rails. A rerun that adds "
        "repairs tries them on the models built, without mapping again.")
    originals_margin: float = option(
        0.05, "auto: a variant registering as many images as the originals is kept over them "
        "only with more than this fraction more points; a near tie goes to the originals, "
        "whose keypoints sit on unaltered pixels.")
    restarts: int = option(3, "Seeds (seed+1, seed+2, ...) the restart repair maps from.")
    repair_window: int = option(5, "Images on each side of a break whose pairs window matches.")
    seed: int = option(0, "Random seed of RANSAC and the mapper, for repeatable models.")
    mapper_threads: int = option(
        0, "Threads of mapping and repairs; 0: --jobs. With 1, the same --seed gives the same "
        "model; with more, COLMAP's mapper sums in another order each run, and a model on a "
        "knife's edge can split differently.")
    dense: bool = option(False, "Finish with 'dense' (its options from the config file's "
                                "[dense] table).")

    def __post_init__(self) -> None:
        _check(self.repair_window >= 1, "reconstruct.repair_window must be >= 1")
        _check(self.restarts >= 1, "reconstruct.restarts must be >= 1")
        _check(self.mapper_threads >= 0, "reconstruct.mapper_threads must be >= 0")
        _check(self.originals_margin >= 0, "reconstruct.originals_margin must be >= 0")
        _check(not self.loop_detection or self.matcher == "sequential",
               "reconstruct.loop_detection works with matcher = sequential only")
        _check(bool(self.vocab_tree) or not (self.loop_detection or self.matcher == "vocabtree"),
               "reconstruct.vocab_tree is needed for matcher = vocabtree and loop_detection "
               "(cmapsfm never downloads one)")
        _check(self.exhaustive_max_images >= 2, "reconstruct.exhaustive_max_images must be >= 2")
        _check(self.sequential_overlap >= 1, "reconstruct.sequential_overlap must be >= 1")
        _check(self.retrieval_images >= 0, "reconstruct.retrieval_images must be >= 0")
        _check(self.loop_period >= 1, "reconstruct.loop_period must be >= 1")
        _check(self.cluster_size >= 10, "reconstruct.cluster_size must be >= 10")
        _check(self.cluster_overlap >= 1, "reconstruct.cluster_overlap must be >= 1")
        _check(self.spatial_max_distance > 0, "reconstruct.spatial_max_distance must be > 0")
        _check(self.max_num_matches >= 16, "reconstruct.max_num_matches must be >= 16")
        _check(self.max_image_size >= 64, "reconstruct.max_image_size must be >= 64")
        _check(self.max_features >= 16, "reconstruct.max_features must be >= 16")
        _check(self.first_octave in (-1, 0, 1), "reconstruct.first_octave must be -1, 0 or 1")
        _check(self.min_model_size >= 2, "reconstruct.min_model_size must be >= 2")


@dataclass(frozen=True)
class DenseOptions:
    """Options of ``dense``: CPU multi-view stereo on the undistorted originals, fusion, mesh."""

    quality: Literal["fast", "quality"] = option(
        "fast", "fast: a plane sweep; quality: PatchMatch over slanted planes seeded by a "
        "half-resolution sweep, then a geometric-consistency check against the neighbours' maps.")
    max_image_size: int = option(1200, "Long side of the undistorted images depth is computed at.")
    num_sources: int = option(4, "Source views per reference image (by shared sparse points).")
    num_planes: int = option(0, "Depth planes of the sweep (quality: of its seed); 0: 80.")
    patchmatch_iterations: int = option(2, "quality: PatchMatch iterations (each two passes).")
    window: int = option(7, "NCC window side in pixels (odd).")
    min_score: float = option(0.5, "Lowest NCC (mean of the best 2 sources) a depth keeps.")
    texture_noise: float = option(
        1.0, "A pixel is matched only where its window's variance exceeds this many times "
        "the image's noise variance (estimated from its finest detail), capped at a standard "
        "deviation of 2.55 gray levels, so that murky water's faint texture is matched; 0: "
        "the fixed 2.55 alone.")
    min_num_pixels: int = option(
        3, "Fusion: fewest views of a fused point (COLMAP's 5 drops most points with few views).")
    max_reproj_error: float = option(2.0, "Fusion: largest reprojection error, pixels.")
    max_depth_error: float = option(0.02, "Fusion: largest relative depth difference.")
    max_normal_error: float = option(
        40.0, "Fusion: largest normal angle, degrees (COLMAP's 10 suits PatchMatch normals; "
        "normals from a swept depth map are noisier).")
    fusion_threads: int = option(
        1, "Fusion threads; 0: one per core. With more than one, COLMAP's fusion visits pixels "
        "in a varying order and the point count changes from run to run (by ~0.1%).")
    mesh: bool = option(False, "Also build a Poisson mesh (dense/mesh.ply).")
    mesh_depth: int = option(9, "Poisson octree depth (COLMAP's 13 gave empty meshes here).")
    mesh_trim: float = option(5.0, "Poisson trim value (0-10).")
    texture: bool = option(
        False, "Also a textured mesh (implies --mesh; dense/textured/: OBJ with MTL and PNG, "
        "and GLB), painted from the undistorted originals.")
    texture_faces: int = option(100_000, "Faces the mesh is simplified to before texturing.")
    texture_size: int = option(2048, "Side of the square texture, in pixels.")

    def __post_init__(self) -> None:
        _check(self.max_image_size >= 64, "dense.max_image_size must be >= 64")
        _check(2 <= self.num_sources <= 16, "dense.num_sources must be in 2..16")
        _check(self.num_planes == 0 or self.num_planes >= 8, "dense.num_planes must be 0 or >= 8")
        _check(self.window >= 3 and self.window % 2 == 1, "dense.window must be odd and >= 3")
        _check(1 <= self.patchmatch_iterations <= 8, "dense.patchmatch_iterations must be 1..8")
        _check(-1 <= self.min_score < 1, "dense.min_score must be in [-1, 1)")
        _check(self.texture_noise >= 0, "dense.texture_noise must be >= 0")
        _check(self.min_num_pixels >= 2, "dense.min_num_pixels must be >= 2")
        _check(self.fusion_threads >= 0, "dense.fusion_threads must be >= 0")
        _check(5 <= self.mesh_depth <= 14, "dense.mesh_depth must be in 5..14")
        _check(0 <= self.mesh_trim <= 10, "dense.mesh_trim must be in 0..10")
        _check(self.texture_faces >= 100, "dense.texture_faces must be >= 100")
        _check(256 <= self.texture_size <= 16384, "dense.texture_size must be in 256..16384")


@dataclass(frozen=True)
class ExportOptions:
    """Options of ``export``: the main sparse model in a layout other tools read."""

    format: Literal["colmap", "nerfstudio", "ply", "obj", "glb", "las", "laz"] = option(
        "colmap", "colmap: undistorted original images + sparse/0 (COLMAP's GUI, 3D Gaussian "
        "Splatting, nerfstudio's colmap data); nerfstudio: the same plus transforms.json; ply: "
        "the sparse points in their colours and the camera centres; obj, glb: the textured "
        "mesh of 'dense --texture'; las, laz: the dense cloud (else the sparse points) in "
        "colour, in the site plan's frame (over ortho's GeoTIFFs).")
    max_image_size: int = option(0, "Long side of the undistorted images; 0: full size.")

    def __post_init__(self) -> None:
        _check(self.max_image_size == 0 or self.max_image_size >= 64,
               "export.max_image_size must be 0 or >= 64")


@dataclass(frozen=True)
class OrthoOptions:
    """Options of ``ortho``: the site plan, an orthomosaic and a height map from above."""

    gsd: float = option(
        0.0, "Ground sampling distance, the plan's pixel size, in model units (metres after "
        "'cmapsfm scale'); 0: what the images resolve at the scene.")
    source: Literal["auto", "dense", "sparse"] = option(
        "auto", "The points the plan is made of: the dense cloud (auto, when there is one) or "
        "the sparse model's points.")
    max_size: int = option(8000, "Longest side of the plan in pixels: a finer --gsd is "
                                 "coarsened to fit.")
    fill: int = option(2, "Empty cells within this many cells of a filled one are filled "
                          "from their neighbours; 0: none.")

    def __post_init__(self) -> None:
        _check(self.gsd >= 0, "ortho.gsd must be >= 0")
        _check(self.max_size >= 16, "ortho.max_size must be >= 16")
        _check(0 <= self.fill <= 50, "ortho.fill must be in 0..50")


#: Marker dictionaries ``scale --markers`` takes (OpenCV's ``cv2.aruco`` names without ``DICT_``).
MARKER_DICTIONARIES = tuple(f"{n}X{n}_{k}" for n in range(4, 8) for k in (50, 100, 250, 1000)) \
    + ("APRILTAG_16H5", "APRILTAG_25H9", "APRILTAG_36H10", "APRILTAG_36H11",
       "ARUCO_MIP_36H12", "ARUCO_ORIGINAL")


@dataclass(frozen=True)
class ScaleOptions:
    """Options of ``scale``: the model in metres, from markers of known size or one length."""

    markers: str = option(
        "", "ArUco or AprilTag dictionary of the markers laid in the scene (4X4_50, "
        "APRILTAG_36H11, ...): their corners are triangulated in the model.")
    marker_size: float = option(0.0, "Side of each marker's black square, in metres.")
    distance: str = option(
        "", "Two model points and the metres between them: IMG:X,Y IMG:X,Y METRES (pixels of "
        "the original images; each end is the model point observed nearest the pixel).",
        nargs=3)
    gcp: str = option(
        "", "Ground control points, a CSV with a header: id,x,y,z[,accuracy][,check] (id: a "
        "marker id of --markers, or \"IMG:X,Y\" quoted). The model is fitted onto them "
        "(scale, rotation and translation); rows with check=1 are left out of the fit and "
        "their errors are the survey's accuracy.")
    crs: str = option(
        "", "With --gcp: the coordinate reference system the control points are in (an EPSG "
        "code such as EPSG:32633, or WKT); the site plan's GeoTIFFs and the LAS/LAZ cloud "
        "carry it. Empty: a local engineering CRS.")

    def __post_init__(self) -> None:
        _check(not self.crs or bool(self.gcp), "scale.crs needs scale.gcp")
        _check_dictionary("scale", self.markers)
        _check(self.marker_size >= 0, "scale.marker_size must be >= 0")
        _check(not self.markers or self.marker_size > 0 or self.gcp,
               "scale.markers needs scale.marker_size (metres) > 0, or scale.gcp")
        _check(len(self.distance.split()) in (0, 3),
               "scale.distance takes IMG:X,Y IMG:X,Y METRES")


@dataclass(frozen=True)
class ChangeOptions:
    """Options of ``change``: a second survey of a site moved into the first's frame, and
    the height gained and lost between them."""

    to: str = option("", "Workspace of the first survey of the site; required. The second "
                         "(-w) is moved into its frame, and only -w is written.")
    markers: str = option(
        "", "Register by the markers both surveys saw (their dictionary: 4X4_50, ...); "
        "empty: by the control points both were fitted to, else by the surveys' features.")
    threshold: float = option(
        0.0, "Least height difference that counts as change (model units; metres after "
        "'cmapsfm scale'); 0: three times the difference's spread on the plan.")
    min_cells: int = option(100, "Fewest plan cells a change covers to be reported.")
    gsd: float = option(0.0, "Cell size of the comparison, in the first survey's units; 0: "
                             "twice what its images resolve at the scene.")
    fill: int = option(2, "Empty cells within this many cells of a filled one are filled "
                          "from their neighbours before the surveys are compared.")

    def __post_init__(self) -> None:
        _check_dictionary("change", self.markers)
        _check(self.threshold >= 0, "change.threshold must be >= 0")
        _check(self.min_cells >= 1, "change.min_cells must be >= 1")
        _check(self.gsd >= 0, "change.gsd must be >= 0")
        _check(0 <= self.fill <= 50, "change.fill must be in 0..50")


@dataclass(frozen=True)
class ExecutorOptions:
    """Where per-image and per-pair work runs, and how much of it at once (every stage)."""

    jobs: int = option(0, "Worker processes (and the mapper's threads); 0: one per CPU core.",
                       short="-j")
    kind: Literal["local", "dask"] = option(
        "local", "local: a process pool of --jobs workers on this machine; dask: the tasks go "
        "to a Dask cluster (--scheduler), mapping and the database stay here.",
        flag="--executor")
    scheduler: str = option(
        "", "Dask scheduler address (tcp://host:8786) or scheduler file (JSON); empty with "
        "--executor dask starts a LocalCluster of --jobs worker processes.")
    retries: int = option(2, "Dask: times a task is retried after a lost worker or a crash "
                             "(bad input is never retried).")
    timeout: float = option(60.0, "Dask: seconds to wait for the scheduler and a first worker.")

    def __post_init__(self) -> None:
        _check(self.jobs >= 0, "executor.jobs must be >= 0")
        _check(0 <= self.retries <= 10, "executor.retries must be in 0..10")
        _check(self.timeout > 0, "executor.timeout must be > 0")


@dataclass(frozen=True)
class PreviewOptions:
    """Options of ``colormap preview``: one contact sheet of every map on one image."""

    output: str = option("", "Contact sheet to write (.png or .jpg); required.", short="-o")
    tile_size: int = option(320, "Tile width in pixels.")
    max_size: int = option(1024, "Long side the keypoints are counted at.")
    count_keypoints: bool = option(True, "Label each tile with its SIFT keypoint count "
                                         "(--no-count-keypoints is faster).")
    force: bool = option(False, "Overwrite --output even when it is a file cmapsfm did not "
                                "write (a photo, say).")

    def __post_init__(self) -> None:
        _check(64 <= self.tile_size <= 2000, "preview.tile_size must be in 64..2000")
        _check(self.max_size >= 64, "preview.max_size must be >= 64")


@dataclass(frozen=True)
class CompareOptions:
    """Options of ``compare``: which variants, and the ground truth to measure them against."""

    variants: str = option(
        "original,enhanced,top3", "Comma-separated: original, enhanced, colormap names, topN "
        "(the selection's best N colormaps).")
    gt: str = option(
        "", "Ground-truth cameras: a COLMAP model folder, a folder of Strecha .camera files, "
        "a Middlebury *_par.txt, or a simulation's truth/ (then the dense cloud, height map "
        "and orthomosaic of the main build are measured too).")
    densities: str = option(
        "", "Comma-separated --min-features values: each variant is reconstructed at each "
        "(e.g. 0,2000); empty: at --min-features only.")

    def __post_init__(self) -> None:
        for value in (v.strip() for v in self.densities.split(",") if v.strip()):
            _check(value.isdigit(), f"compare.densities must be whole numbers, not {value!r}")


@dataclass(frozen=True)
class ReportOptions:
    """Options of the HTML report (``reports/report.html``, ``compare.html``)."""

    samples: int = option(3, "Images shown side by side as original, enhanced and the variant "
                             "used, and as depth maps: spread through the capture order.")
    max_points: int = option(150_000, "Points drawn in each cloud view (counts are always of "
                                      "every point).")

    def __post_init__(self) -> None:
        _check(0 <= self.samples <= 24, "report.samples must be in 0..24")
        _check(self.max_points >= 1000, "report.max_points must be >= 1000")


@dataclass(frozen=True)
class SimulateOptions:
    """Options of ``simulate``: a survey of a synthetic reef plot, rendered with its truth."""

    output: str = option("", "Folder to write: images/ (or video.mp4) and truth/; required.",
                         short="-o")
    frames: int = option(400, "Frames to render; the plot is sized so the path takes this "
                              "many (with --plot: at most this many; 0: all the path needs).")
    textures: str = option(
        "", "Folder of real photos the seafloor's albedo is cut from (crops, recoloured to "
        "neutral); empty: band-limited noise, which SIFT does not find as it finds a reef.")
    path: Literal["lawnmower", "transect", "spiral"] = option(
        "lawnmower", "lawnmower: strips with side overlap, joined by short legs; transect: "
        "one straight line; spiral: outwards from the plot's centre.")
    water: Literal["clear", "coastal", "turbid"] = option(
        "clear", "Water type of the image formation model (Akkaynak & Treibitz 2018): "
        "per-channel attenuation of the direct signal and backscatter, clear to turbid.")
    water_scale: float = option(1.0, "Multiplies the water's coefficients (0: no water, as "
                                     "in air; 2: twice as murky).")
    depth: float = option(10.0, "Metres below the surface: the ambient light is filtered "
                                "over this much water before it reaches the floor.")
    light: float = option(0.0, "A light on the camera (its strength: 1 lights a floor 1 m "
                               "away as daylight at the surface would); 0: ambient light "
                               "only.")
    altitude: float = option(1.5, "Metres above the floor (its level over the metre around; "
                                  "higher over what stands tall).")
    plot: float = option(0.0, "Side of the square plot in metres; 0: sized by --frames.")
    forward_overlap: float = option(0.8, "Share of a frame's footprint the next one sees.")
    side_overlap: float = option(0.6, "Share of a strip's footprint the next strip sees.")
    speed: float = option(0.3, "Metres per second along the path.")
    fps: float = option(0.0, "Frames per second (each frame speed/fps metres after the last); "
                             "0: stills spaced by --forward-overlap.")
    exposure: float = option(0.008, "Exposure in seconds: motion blur along the camera's own "
                                    "motion; 0: none.")
    noise: float = option(2.0, "Sensor noise: standard deviation at mid-grey, in 8-bit "
                               "levels (shot noise grows with the signal).")
    width: int = option(1280, "Frame width in pixels.")
    height: int = option(720, "Frame height in pixels.")
    fov: float = option(86.0, "Horizontal field of view in degrees, distortion aside (a "
                              "GoPro-like wide lens behind a flat port).")
    markers: bool = option(False, "Lay ArUco markers (4X4_50) on the floor at known places "
                                  "(truth/markers.csv); the floor is flattened under each.")
    marker_size: float = option(0.15, "Side of each marker's black square, in metres.")
    marker_spacing: float = option(3.0, "Distance between neighbouring markers, in metres "
                                   "(a grid over the plot, at most 7 x 7).")
    wreck: bool = option(False, "A wreck-like block on the plot: a hull with steep sides.")
    video: bool = option(False, "Write video.mp4 instead of images/ (named by 'cmapsfm "
                                "frames' in truth/).")
    jpeg_quality: int = option(90, "Quality of the JPEG frames (1-100).")
    seed: int = option(0, "Seed of the floor, the texture, the path's wobble and the noise.")
    site: str = option(
        "", "An earlier simulation's folder to survey again (a repeat survey): its floor, "
        "albedo and markers, flown with this run's path, water, altitude and seed; --plot "
        "defaults to the site's.")
    changes: int = option(0, "With --site: coral heads changed since, in turn grown, added "
                             "and removed, each by a known volume (truth/changes.csv).")
    shift: float = option(0.0, "With --site: metres east the plot's centre moves from the "
                               "site's (a repeat survey that covers part of the first).")

    def __post_init__(self) -> None:
        _check(self.frames >= 0, "simulate.frames must be >= 0")
        _check(self.changes >= 0, "simulate.changes must be >= 0")
        _check(bool(self.site) or not (self.changes or self.shift),
               "simulate.changes and simulate.shift need simulate.site")
        _check(self.frames >= 2 or self.plot > 0 or bool(self.site),
               "simulate needs --frames of at least 2, --plot or --site")
        _check(self.water_scale >= 0, "simulate.water_scale must be >= 0")
        _check(self.depth >= 0, "simulate.depth must be >= 0")
        _check(self.light >= 0, "simulate.light must be >= 0")
        _check(0.2 <= self.altitude <= 50, "simulate.altitude must be in 0.2..50 (metres)")
        _check(self.plot == 0 or 0.5 <= self.plot <= 500, "simulate.plot must be 0 or in "
                                                            "0.5..500 (metres)")
        _check(0 <= self.forward_overlap < 1, "simulate.forward_overlap must be in [0, 1)")
        _check(0 <= self.side_overlap < 1, "simulate.side_overlap must be in [0, 1)")
        _check(self.speed > 0, "simulate.speed must be > 0")
        _check(self.fps >= 0, "simulate.fps must be >= 0")
        _check(0 <= self.exposure <= 1, "simulate.exposure must be in 0..1 (seconds)")
        _check(self.noise >= 0, "simulate.noise must be >= 0")
        _check(64 <= self.width <= 8192 and 64 <= self.height <= 8192,
               "simulate.width and simulate.height must be in 64..8192")
        _check(20 <= self.fov <= 150, "simulate.fov must be in 20..150 (degrees)")
        _check(self.marker_size > 0, "simulate.marker_size must be > 0")
        _check(self.marker_spacing > 2 * self.marker_size,
               "simulate.marker_spacing must exceed twice the marker size")
        _check(1 <= self.jpeg_quality <= 100, "simulate.jpeg_quality must be in 1..100")


#: The config-file table of each stage.
@dataclass(frozen=True)
class PipelineOptions:
    """The options of every stage ``run`` calls: the one bundle a stage that drives others
    (``run``, ``reconstruct`` with ``--variant auto``, ``compare``) takes."""

    input: InputOptions = field(default_factory=InputOptions)
    frames: FramesOptions = field(default_factory=FramesOptions)
    features: FeatureOptions = field(default_factory=FeatureOptions)
    enhance: EnhanceOptions = field(default_factory=EnhanceOptions)
    select: SelectOptions = field(default_factory=SelectOptions)
    reconstruct: ReconstructOptions = field(default_factory=ReconstructOptions)
    dense: DenseOptions = field(default_factory=DenseOptions)
    report: ReportOptions = field(default_factory=ReportOptions)


STAGES: dict[str, type] = {"input": InputOptions, "frames": FramesOptions,
                           "features": FeatureOptions,
                           "enhance": EnhanceOptions,
                           "colormap": ColormapOptions,
                           "preview": PreviewOptions, "select": SelectOptions,
                           "reconstruct": ReconstructOptions, "dense": DenseOptions,
                           "compare": CompareOptions, "export": ExportOptions,
                           "scale": ScaleOptions, "ortho": OrthoOptions,
                           "change": ChangeOptions,
                           "report": ReportOptions, "simulate": SimulateOptions,
                           "executor": ExecutorOptions}


def _check_dictionary(stage: str, markers: str) -> None:
    name = markers.upper().removeprefix("DICT_")
    _check(not markers or name in MARKER_DICTIONARIES,
           f"{stage}.markers must be one of {', '.join(MARKER_DICTIONARIES)}, not {markers!r}")


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise OptionsError(message)


def load_config(path: str | Path | None) -> dict[str, dict[str, Any]]:
    """Read a TOML (``.toml``) or YAML (``.yaml``/``.yml``) config file into
    ``{stage: {key: value}}``.

    Unknown stages and keys are errors naming the file (and the table a misplaced key belongs
    in).
    """
    if path is None:
        return {}
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise OptionsError(f"cannot read config file: {err.strerror}", path) from None
    except UnicodeDecodeError as err:
        raise OptionsError(f"config file is not UTF-8 text (byte {err.start})", path) from None
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            raise OptionsError("config file must end in .toml, .yaml or .yml", path)
    except (tomllib.TOMLDecodeError, ValueError) as err:
        raise OptionsError(f"not valid {path.suffix[1:].upper()}: {err}", path) from None
    except Exception as err:  # yaml.YAMLError, without importing yaml up front
        if type(err).__module__.startswith("yaml"):
            raise OptionsError(f"not valid YAML: {str(err).splitlines()[0]}", path) from None
        raise
    if not isinstance(data, dict):
        raise OptionsError("config file must hold one table per stage", path)
    for stage, table in data.items():
        if stage not in STAGES:
            raise OptionsError(f"unknown stage [{stage}] (known: {', '.join(STAGES)})", path)
        if not isinstance(table, dict):
            raise OptionsError(f"[{stage}] must be a table of key = value", path)
        for key in table:
            if key not in _fields(STAGES[stage]):
                home = [other for other, cls in STAGES.items() if key in _fields(cls)]
                raise OptionsError(
                    f"unknown option {key!r} in config [{stage}]" + (
                        f"; it belongs in [{'] or ['.join(home)}]" if home else
                        f" (known: {', '.join(_fields(STAGES[stage]))})"), path)
    return data


def resolve(
    stage: str,
    config: Mapping[str, Mapping[str, Any]] | None = None,
    flags: Mapping[str, Any] | None = None,
    environ: Mapping[str, str] | None = None,
    config_file: str | Path | None = None,
) -> Any:
    """Build the options of ``stage``: defaults < config table < environment < flags.

    ``flags`` entries whose value is ``None`` (a flag not given) are ignored. A bad value in
    the config table is an :class:`OptionsError` naming ``config_file``.
    """
    cls = STAGES[stage]
    values: dict[str, Any] = {}
    try:
        for key, value in (config or {}).get(stage, {}).items():
            values[key] = _coerce(cls, key, value, f"config [{stage}]",
                                  f"config [{stage}] {key}")
        if values:
            cls(**values)  # the file's values alone: a check that fails is the file's
    except OptionsError as err:
        raise OptionsError(str(err), config_file) from None
    env = _from_environ(stage, cls, os.environ if environ is None else environ)
    for key, value in env.items():
        variable = f"CMAPSFM_{stage.upper()}_{key.upper()}"
        values[key] = _coerce(cls, key, value, "environment", f"environment variable {variable}")
    for key, value in (flags or {}).items():
        if value is not None:
            values[key] = _coerce(cls, key, value, "flag", f"flag {key}")
    return cls(**values)


def _from_environ(stage: str, cls: type, environ: Mapping[str, str]) -> dict[str, str]:
    prefix = f"CMAPSFM_{stage.upper()}_"
    out = {}
    for name, value in environ.items():
        if name.startswith(prefix):
            key = name[len(prefix):].lower()
            if key not in _fields(cls):
                raise OptionsError(f"unknown option in environment variable {name}")
            out[key] = value
    return out


def _fields(cls: type) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls)}


_BOOL_WORDS = ("1", "true", "yes", "on", "0", "false", "no", "off")


def _coerce(cls: type, key: str, value: Any, source: str, where: str) -> Any:
    """Check ``value`` against the field's type; strings (environment) are parsed."""
    fields = _fields(cls)
    if key not in fields:
        raise OptionsError(
            f"unknown option {key!r} in {source} (known: {', '.join(fields)})"
        )
    kind = typing.get_type_hints(cls)[key]
    if typing.get_origin(kind) is Literal:
        choices = typing.get_args(kind)
        if value not in choices:
            raise OptionsError(
                f"{where} must be one of {', '.join(map(str, choices))}, not {value!r}")
        return value
    if typing.get_origin(kind) in (types.UnionType, typing.Union):  # Optional[X]
        if value is None or (isinstance(value, str) and value.lower() in ("", "none")):
            return None
        kind = next(a for a in typing.get_args(kind) if a is not type(None))
    if kind is bool:
        if isinstance(value, str) and value.lower() in _BOOL_WORDS:
            return value.lower() in ("1", "true", "yes", "on")
        if isinstance(value, bool):
            return value
    elif kind in (int, float):
        numbers = (int,) if kind is int else (int, float)  # a float is no int, an int a float
        if isinstance(value, str):
            try:
                return kind(value)
            except ValueError:
                pass
        elif isinstance(value, numbers) and not isinstance(value, bool):
            return kind(value)
    elif kind is str:
        if isinstance(value, str):
            return value
    else:  # pragma: no cover - a field type this module does not know is a programming error
        raise TypeError(f"unsupported option type {kind} for {cls.__name__}.{key}")
    raise OptionsError(f"{where} must be {kind.__name__}, not {value!r}")


def to_dict(opts: Any) -> dict[str, Any]:
    """Plain ``{key: value}`` of an options object, in field order (TOML-safe: no ``None``)."""
    return {k: v for k, v in dataclasses.asdict(opts).items() if v is not None}


def help_of(cls: type, key: str) -> str:
    """The documented meaning and default of one option, for ``--help``."""
    f = _fields(cls)[key]
    default = "empty" if f.default == "" else f.default
    return f"{f.metadata['help']} [default: {default}]"
