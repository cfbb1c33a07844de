"""Does ``scale --gcp``'s check-point error say how far off the survey is?

    python benchmarks/check_points.py [--noise 0 0.002 0.005] [--work DIR]
        [--rows results/check_points.jsonl]

A simulated plot with 16 markers (24 frames of 640 x 360, GSD about 4 mm) is built once. Then,
for each ``--noise`` (metres, one standard deviation per axis), a copy of its model is fitted
to control points whose coordinates are the markers' true centres plus that much survey noise,
every third marker a check point, each coordinate's accuracy stated as that noise (0 for exact
ones). The reported figure is the check points' RMSE against their surveyed (noisy)
coordinates; the estimate is that error less what the stated accuracy explains
(``cmapsfm.survey.control.estimated_error``); the true one is against where the markers
really are. The target: the figure within a factor of 1.5 of the true error.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import results

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"cmapsfm {args[0]}: {done.stderr[-2000:]}")
    return done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.002, 0.005])
    parser.add_argument("--seeds", type=int, default=5, help="noise draws per level")
    parser.add_argument("--work", type=Path, default=Path("check_points_work"))
    parser.add_argument("--rows", type=Path, default=results.path_of("check_points"))
    args = parser.parse_args()
    plot, built = args.work / "plot", args.work / "ws"
    if not (built / "sparse" / "0" / "images.bin").exists():
        _cli("simulate", "-o", plot, "--frames", 24, "--width", 640, "--height", 360,
             "--textures", ROOT / "data" / "samples" / "images", "--markers",
             "--marker-spacing", 0.6, "--seed", 5, "-q")
        _cli("reconstruct", plot / "images", "-w", built, "--variant", "original",
             "--camera-model", "OPENCV", "-q")
    gsd = json.loads((plot / "truth" / "survey.json").read_text())["gsd_m"]
    markers = [row.split(",") for row in
               (plot / "truth" / "markers.csv").read_text().splitlines()[1:]]
    print("| survey noise (mm) | draw | check RMSE (mm) | estimate (mm) | true (mm) | "
          "check RMSE / true | estimate / true |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for sigma in args.noise:
        for draw in range(args.seeds if sigma else 1):
            rng = np.random.default_rng(draw)
            noise = {m[0]: rng.normal(0, sigma, 3) for m in markers}
            rows = ["id,x,y,z,accuracy,check"]
            for k, m in enumerate(markers):
                x, y, z = np.array(m[1:4], float) + noise[m[0]]
                rows.append(f"{m[0]},{x},{y},{z},{sigma},{int(k % 3 == 2)}")
            ws = args.work / f"fit-{sigma}-{draw}"
            shutil.rmtree(ws, ignore_errors=True)
            shutil.copytree(built, ws)
            gcp = args.work / f"gcp-{sigma}-{draw}.csv"
            gcp.write_text("\n".join(rows) + "\n")
            done = _cli("scale", "-w", ws, "--gcp", gcp, "--markers", "4X4_50", "--json", "-q")
            control = json.loads(done.stdout[done.stdout.index("{"):])["control"]
            points = control["points"]
            estimate = (control["estimated_error_m"] or {}).get("total")  # None: exact
            checks = [p for p, v in points.items() if v["use"] == "check"]
            reported = np.array([points[p]["error_m"] for p in checks])
            true = reported + np.array([noise[p] for p in checks])  # fitted less the truth
            r, t = (float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) for e in (reported, true))
            estimate = r if estimate is None else estimate
            print(f"| {1000 * sigma:.1f} | {draw} | {1000 * r:.2f} | {1000 * estimate:.2f} | "
                  f"{1000 * t:.2f} | {r / t:.2f} | {estimate / t:.2f} |", flush=True)
            results.append(args.rows, {"noise_mm": 1000 * sigma, "draw": draw,
                                       "reported_mm": round(1000 * r, 3),
                                       "estimate_mm": round(1000 * estimate, 3),
                                       "true_mm": round(1000 * t, 3), "ratio": round(r / t, 3),
                                       "estimate_ratio": round(estimate / t, 3),
                                       "checks": len(checks), "gsd_mm": round(1000 * gsd, 3)})
    print(f"\nGSD {1000 * gsd:.2f} mm; {len(markers)} markers, a third of them check points.")


if __name__ == "__main__":
    main()
