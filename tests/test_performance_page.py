"""The performance page's table of today's figures is the benchmarks' result files'."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))

import make_performance  # noqa: E402


def test_the_table_is_written_from_the_result_files():
    done = subprocess.run([sys.executable, str(ROOT / "docs" / "make_performance.py"),
                           "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def _reef(frames, pipeline, wall, cpu, **more):
    return {"frames": frames, "pipeline": pipeline, "water": "clear", "camera_model": "OPENCV",
            "wall": wall, "cpu": cpu, "date": "2026-01-01", **more}


def test_a_target_reads_the_latest_row_and_says_when_it_is_missed():
    rows = [_reef(250, "cmapsfm", 100.0, 200.0), _reef(1000, "cmapsfm", 900.0, 900.0),
            _reef(1000, "cmapsfm", 400.0, 800.0)]
    fig = make_performance.reef_growth(rows)
    # 4x the frames in 4x the time is an exponent of 1; the first 1,000-frame row is older.
    assert fig.text.startswith("1.00 in wall time, 1.00 in CPU time") and fig.met
    rows.append(_reef(1000, "cmapsfm", 1600.0, 1600.0))
    assert not make_performance.reef_growth(rows).met


def test_a_target_without_its_rows_is_not_measured():
    alone = [_reef(1000, "cmapsfm", 10.0, 10.0, points=5)]
    assert make_performance._against("plain", 0.5, False)(alone) is None
    fig = make_performance._against("plain", 0.5, False)(alone + [_reef(1000, "plain", 40.0, 1.0,
                                                                        points=4)])
    assert fig.met and fig.text.startswith("0.25x plain's wall")
