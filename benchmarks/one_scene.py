"""Models that take turns along the capture order (``cmapsfm.sfm.rigid``): the first mapping
of every shared set, its skipped-stretch splits and murky variants, and the open-water clip,
one run each, so that a real set the check would call "no one scene" shows up.

    python benchmarks/one_scene.py [--datasets samples opensfm_lund ...] [--max-images 60]

For each set: ``reconstruct --variant original --repair off`` (the check runs after the first
mapping, before any repair), then the models' split along the capture order: consecutive
pairs with a registered frame, those not in one model (in two, or one frame left out)
though strongly linked, and their median inliers against the pairs within a model. A row is
a false no when a set whose frames are one rigid scene is called moving; the moving clips
(``hopeless.py --clip moving``, the test's, and the first 20 frames of each) must be.
"""

from __future__ import annotations

import argparse
import re
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import results
from bench_inputs import each_dataset, every_nth, first_images, images_of
from hopeless import clip
from turbid import LEVELS, make_turbid

from cmapsfm.core.errors import NoOneSceneError, TooFewMatchesError
from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image
from cmapsfm.model.sparse import read_models
from cmapsfm.sfm.reconstruct import build_model
from cmapsfm.sfm.rigid import interleaving
from cmapsfm.testing import moving_clip

DEFAULT = ["samples", "strecha_fountain-P11", "opensfm_lund", "middlebury_templeRing",
           "middlebury_dinoSparseRing", "subvo_pool"]


def row(label: str, images: Path, scratch: Path, opts: ReconstructOptions, moving: bool,
        pool: LocalExecutor) -> dict:
    ws = Workspace.create(scratch / ("ws-" + re.sub(r"\W+", "-", label)), images)
    start = time.perf_counter()
    said = ""
    try:
        build_model(ws, "original", opts, executor=pool)
    except NoOneSceneError:
        said = "no one scene"
    except TooFewMatchesError as err:
        said = f"other no: {str(err).split(': ', 1)[-1][:60]}"
    seconds = time.perf_counter() - start
    paths = ws.models()
    models = read_models(paths) or read_models(paths.fragments)
    names = sorted(p.name for p in images.iterdir())
    found = interleaving(paths.database_path, names, models)
    out = {"set": label, "images": len(names), "models": [m.num_reg_images() for m in models],
           "said": said or "a model", "seconds": round(seconds, 1), "moving": moving,
           "false_no": said == "no one scene" and not moving,
           "missed": moving and said != "no one scene"}
    if found is not None:
        out.update(consecutive=found.consecutive, strong_turns=found.strong_turns,
                   turn_inliers=found.turn_inliers, within_inliers=found.within_inliers,
                   left_out=found.left_out)
    print(f"{label:<32}{len(names):>7}  {str(out['models']):<18}{out.get('consecutive', '-'):>6}"
          f"{out.get('strong_turns', '-'):>8}{out.get('turn_inliers', 0):>9.0f}"
          f"{out.get('within_inliers', 0):>8.0f}{seconds:>8.0f}  {out['said']}", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="*", default=DEFAULT)
    parser.add_argument("--max-images", type=int, default=60)
    parser.add_argument("--gaps", nargs="*", type=int, default=[16, 20])
    parser.add_argument("--murky", nargs="*", default=["moderate"])
    parser.add_argument("--every", nargs="*", type=int, default=[4],
                        help="subvo_full at every Nth frame (4: 55 frames, a 17 s gap)")
    parser.add_argument("--no-clip", action="store_true")
    parser.add_argument("--rows", type=Path, default=results.path_of("one_scene"))
    args = parser.parse_args()
    opts = ReconstructOptions(repair="off")
    print(f"{'set':<32}{'images':>7}  {'models':<18}{'pairs':>6}{'turns':>8}"
          f"{'turn inl':>9}{'in inl':>8}{'s':>8}  verdict")
    with tempfile.TemporaryDirectory() as tmp, LocalExecutor() as pool:
        scratch = Path(tmp)
        rows = []
        for name, images, work in each_dataset(args.datasets, args.max_images):
            rows.append(row(name, images, work, opts, False, pool))
            for level in args.murky:
                murky = make_turbid(images, work / f"murky-{level}", LEVELS[level])
                rows.append(row(f"{name} {level}", murky, work, opts, False, pool))
        # real splits: a stretch skipped, only the next frame matched (repair.py's --gap)
        for gap in args.gaps:
            for name, images, work in each_dataset(["subvo_pool"], 24, gap=gap):
                rows.append(row(f"subvo_pool gap {gap}", images, work,
                                replace(opts, matcher="sequential", sequential_overlap=1),
                                False, pool))
        for step in args.every:
            work = scratch / f"every{step}"
            images = every_nth(images_of("subvo_full"), step, work / "images")
            rows.append(row(f"subvo_full every {step}th", images, work, opts, False, pool))
        if not args.no_clip:
            images = clip("moving", scratch / "moving" / "images")
            rows.append(row("moving clip", images, scratch / "moving", opts, True, pool))
            # the test's clip (an animal textured from a sample) and the first 20 frames of
            # each: fewer frames leave some out of the models instead of splitting them
            sample = read_image(sorted(images_of("samples").glob("*.jpg"))[5])
            test_clip = moving_clip(sample, scratch / "test-clip" / "images", frames=30,
                                    width=1280, height=720)
            rows.append(row("moving clip (test's)", test_clip, scratch / "test-clip", opts,
                            True, pool))
            for label, frames in (("moving clip", images), ("moving clip (test's)", test_clip)):
                first = scratch / f"first20-{frames.parent.name}"
                rows.append(row(f"{label}, first 20", first_images(frames, 20, first / "images"),
                                first, opts, True, pool))
    for r in rows:
        results.append(args.rows, r)
    false_no = [r["set"] for r in rows if r["false_no"]]
    missed = [r["set"] for r in rows if r["missed"]]
    print(f"false no: {', '.join(false_no) or 'none'}; moving sets missed: "
          f"{', '.join(missed) or 'none'}")


if __name__ == "__main__":
    main()
