"""--global-ba-points covering: each global bundle adjustment first leaves out the points that
add nothing to their images' coverage; the model is the one every point gives."""

import json
import subprocess
import sys
import textwrap

from conftest import ROOT

from cmapsfm.core.options import ReconstructOptions
from cmapsfm.sfm.mapping import global_ba_points_for

# Maps a 40-view synthetic sequence with COLMAP's verbose log in a file, prints the accuracy.
_MAP = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    from cmapsfm.core.colmap import logs_to, pycolmap
    from cmapsfm.core.options import ReconstructOptions
    from cmapsfm.core.workspace import ModelPaths
    from cmapsfm.model.groundtruth import accuracy, model_poses
    from cmapsfm.sfm.mapping import run_mapper
    from cmapsfm.testing import synthetic_sequence
    root, points = Path(sys.argv[1]), sys.argv[2]
    logs_to(root / "logs" / "colmap.log")
    pycolmap.logging.verbose_level = 1
    truth = synthetic_sequence(root / "database.db", 40, noise_px=0.5, seed=3)
    (root / "images").mkdir()
    models = run_mapper(ModelPaths(root, (root / "images",)), root / "images",
                        ReconstructOptions(mapper="incremental", global_ba_points=points,
                                           seed=1), 1, 40)
    print(json.dumps({"registered": [m.num_reg_images() for m in models],
                      **accuracy(models[0], model_poses(truth))}))
""")


def _mapped(root, points: str) -> tuple[dict, str]:
    root.mkdir()
    done = subprocess.run([sys.executable, "-c", _MAP, str(root), points], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    log = "".join(p.read_text() for p in (root / "logs").glob("colmap-*"))
    return json.loads(done.stdout.splitlines()[-1]), log


def test_covering_points_leave_redundant_ones_out_and_keep_the_true_cameras(tmp_path):
    every, every_log = _mapped(tmp_path / "all", "all")
    covering, covering_log = _mapped(tmp_path / "covering", "covering")
    assert "redundant 3D points" not in every_log
    assert "redundant 3D points" in covering_log  # the option reached COLMAP's mapper
    for scores in (every, covering):
        assert scores["registered"] == [40]
        assert scores["centre_error_max_fraction"] < 0.01, scores


def test_auto_leaves_redundant_points_out_from_a_thousand_images():
    opts = ReconstructOptions()
    assert opts.global_ba_points == "auto"
    assert global_ba_points_for(opts, 999) == "all"
    assert global_ba_points_for(opts, 1000) == "covering"
    assert global_ba_points_for(ReconstructOptions(global_ba_points="all"), 5000) == "all"
