"""The soak profile: 1,000 generated corruptions of images, videos, config files and
workspaces (``tests/test_corrupted_*_fuzzed.py`` with ``CMAPSFM_SOAK=1``), two test files
side by side, each case a real run of the CLI.

    python benchmarks/soak.py [--rows results/soak.jsonl]

Prints each generated test's passing, failing and invalid cases (Hypothesis's statistics) and
appends one row: the cases run, those that failed (a traceback, an internal error, a hang, a
changed input or a message that does not name the file), and the wall time. The target
(issue 42): 1,000 cases, none failing.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import results

ROOT = Path(__file__).resolve().parents[1]
FILES = ("tests/test_corrupted_files_fuzzed.py", "tests/test_corrupted_inputs_fuzzed.py")
#: Hypothesis's statistics: the test, then its generate phase's counts.
STATS = re.compile(r"::(test_\w+):\n.*?(\d+) passing, (\d+) failing, and (\d+) invalid", re.S)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=Path, default=results.path_of("soak"))
    args = parser.parse_args()
    start = time.perf_counter()
    env = {**os.environ, "CMAPSFM_SOAK": "1"}
    # -n 0: the two files already run side by side, one process each
    runs = [subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p",
                              "no:cacheprovider", "--hypothesis-show-statistics", name],
                             cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            for name in FILES]
    outputs = [run.communicate()[0] for run in runs]
    seconds = time.perf_counter() - start
    passing = failing = invalid = 0
    for out in outputs:
        for test, *counts in STATS.findall(out):
            p, f, i = map(int, counts)
            print(f"{test:<55}{p:>6} passing {f:>4} failing {i:>4} invalid")
            passing, failing, invalid = passing + p, failing + f, invalid + i
    failed_tests = sum(run.returncode != 0 for run in runs)
    print(f"{passing + failing} cases, {failing} failing, {invalid} invalid, {seconds:.0f} s; "
          f"pytest exit {[run.returncode for run in runs]}")
    if failed_tests:
        for out in outputs:
            print(out[-3000:])
    results.append(args.rows, {"cases": passing + failing, "failing": failing,
                               "invalid": invalid, "seconds": round(seconds, 1),
                               "pytest_failed": failed_tests})


if __name__ == "__main__":
    main()
