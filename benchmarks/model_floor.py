"""What real models hold, to set the floor a model must pass to count as a result.

    python benchmarks/model_floor.py [--size 1024] [--variants original,enhanced]

Reconstructs each shared dataset (and the samples) without repairs and prints every model's
registered images, points per registered image and mean track length, then whether it passes
:data:`cmapsfm.sfm.usable.FLOOR`. A real model must never fall below the floor; the scraps
the floor is for (a 2-image model of 29, 5 of 30 with 48 points) must.
"""

from __future__ import annotations

import argparse

from bench_inputs import each_dataset

from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.model.sparse import read_models
from cmapsfm.sfm.reconstruct import build_model
from cmapsfm.sfm.usable import verdict

NAMES = ["samples", "subvo_pool", "strecha_fountain-P11", "middlebury_templeRing",
         "opensfm_lund", "middlebury_dinoSparseRing"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--variants", default="original,enhanced")
    parser.add_argument("--count", type=int, default=30, help="images per dataset, at most")
    args = parser.parse_args()
    print(f"{'dataset':<24}{'variant':<10}{'images':>7}{'model':>7}{'pts/img':>9}"
          f"{'track':>7}  counts")
    for name, folder, scratch in each_dataset(NAMES, args.count):
        images = len(list(folder.iterdir()))
        for variant in args.variants.split(","):
            ws = Workspace.create(scratch / f"ws-{variant}", folder)
            opts = ReconstructOptions(max_image_size=args.size, repair="off")
            try:
                build_model(ws, variant, opts, enhance_opts=EnhanceOptions())
            except TooFewMatchesError:
                pass  # no usable model: its fragments are kept, and measured below
            models = read_models(ws.models()) + read_models(ws.models().fragments)
            if not models:
                print(f"{name:<24}{variant:<10}{images:>7}{'none':>7}")
            for rec in models:
                ok, why = verdict(rec, images, opts.min_model_size)
                reg = rec.num_reg_images()
                print(f"{name:<24}{variant:<10}{images:>7}{reg:>7}"
                      f"{rec.num_points3D() / max(reg, 1):>9.1f}"
                      f"{rec.compute_mean_track_length():>7.2f}  {'yes' if ok else why}",
                      flush=True)

if __name__ == "__main__":
    main()
