"""The same site again: ``cmapsfm change`` on simulated repeat surveys with known changes.

    python benchmarks/change.py [--plot 3] [--water clear coastal turbid]
        [--routes markers features] [--changes 3] [--seed 7] [--width 640 --height 360]
        [--rows results/change.jsonl] [--work DIR] [--textures DIR] [--table]

The first survey: a lawnmower over a ``--plot`` metre plot in clear water, with markers,
reconstructed (``OPENCV``), made dense and scaled by its markers. Then, in each ``--water``, a
second survey of the same site: a spiral with its own seed, ``--changes`` coral heads grown,
added and removed; and a control: a lawnmower at another seed with nothing changed. Each is
compared with the first by each of ``--routes``. A row per comparison:

- registration: the median distance between a marker corner as the first survey's model put it
  and as the registered second's did, in ground pixels (the target: at most 2);
- volumes gained and lost against the truth's, over the changes at least half of whose
  footprint lies on ground both surveys cover (the target: within 10%); the control's volume;
- the median height difference of unchanged ground, in ground pixels (the target: within 1).

Rows are appended to ``--rows``; ``--table`` prints the rows there.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import results

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True)
    if done.returncode not in (0, 5):
        raise SystemExit(f"cmapsfm {' '.join(map(str, args[:3]))}: {done.stderr[-2000:]}")
    return done


def _survey(work: Path, name: str, size: list, *simulate) -> tuple[Path, Path, float]:
    """Simulate, reconstruct and densify a survey (each step skipped when done)."""
    plot, ws = work / name, work / f"ws-{name}"
    start = time.perf_counter()
    _cli("simulate", "-o", plot, *size, "--frames", 0, "-q", *simulate)
    if not (ws / "sparse" / "0" / "images.bin").exists():
        _cli("reconstruct", plot / "images", "-w", ws, "--variant", "original",
             "--camera-model", "OPENCV", "-q")
    if not (ws / "dense" / "fused.ply").exists():
        _cli("dense", "-w", ws, "-q")
    return plot, ws, time.perf_counter() - start


def _corners(plot: Path, ws: Path) -> dict[int, np.ndarray]:
    from cmapsfm.core.colmap import pycolmap
    from cmapsfm.survey.markers import marker_corners

    model = pycolmap.Reconstruction(str(ws / "sparse" / "0"))
    found = marker_corners(model, plot / "images", "4X4_50")
    return {m: f["corners"] for m, f in found.items() if np.isfinite(f["corners"]).all()}


def _row(first, second, route: str, water: str, kind: str) -> dict:
    from cmapsfm.core.similarity import Similarity
    from cmapsfm.simulate.revisit import read_changes

    (plot_a, ws_a, _), (plot_b, ws_b, built) = first, second
    start = time.perf_counter()
    done = _cli("change", "-w", ws_b, "--to", ws_a, "--json", "-q",
                *(["--markers", "4X4_50"] if route == "markers" else []))
    row = {"water": water, "kind": kind, "route": route,
           "frames": len(list((plot_b / "images").iterdir())),
           "built_s": round(built, 1), "change_s": round(time.perf_counter() - start, 1)}
    if done.returncode:
        return row | {"error": done.stderr.strip().splitlines()[-1]}
    got = json.loads(done.stdout)
    gsd = json.loads((plot_a / "truth" / "survey.json").read_text())["gsd_m"]
    move = Similarity.from_record(got["registration"]["similarity"])
    a, b = _corners(plot_a, ws_a), _corners(plot_b, ws_b)
    shared = sorted(set(a) & set(b))
    gaps = np.linalg.norm(np.concatenate([move.points(b[m]) - a[m] for m in shared]), axis=1) \
        if shared else np.array([np.nan])
    changes = read_changes(plot_b / "truth" / "changes.csv") \
        if (plot_b / "truth" / "changes.csv").exists() else []
    seen = _compared(changes, got, plot_a, ws_a)
    gained = sum(c.volume for c in changes if c.volume > 0)
    lost = -sum(c.volume for c in changes if c.volume < 0)
    return row | {
        "registration_gsd": round(float(np.median(gaps)) / gsd, 3),
        "corners": int(len(gaps)), "refined_deg": round(got["registration"]["refined"]
                                                         ["degrees"], 3),
        "gained": got["gained"], "lost": got["lost"], "true_gained": gained, "true_lost": lost,
        "compared_gained": sum(c.volume for c in seen if c.volume > 0),
        "compared_lost": -sum(c.volume for c in seen if c.volume < 0),
        "changes_compared": f"{len(seen)} of {len(changes)}",
        "regions": len(got["regions"]),
        "regions_at_edge": sum(r["at_edge"] for r in got["regions"]),
        "unchanged_gsd": round(got["median_unchanged"] / gsd, 3),
        "spread_gsd": round(got["spread"] / gsd, 3), "first_compared": got["first_compared"]}


def _compared(changes: list, got: dict, plot_a: Path, ws_a: Path) -> list:
    """The changes at least half of whose footprint lies on ground both surveys cover (the
    difference is set there), found through the first survey's model: the world into it by
    its cameras, then its plan's axes. A footprint, not a centre: a grown head's top can be a
    hole in one cloud while the rest of it is compared."""
    import rasterio

    from cmapsfm.core.colmap import pycolmap
    from cmapsfm.core.similarity import Similarity
    from cmapsfm.model.groundtruth import load_ground_truth, similarity

    if not changes:
        return []
    model = pycolmap.Reconstruction(str(ws_a / "sparse" / "0"))
    truth = load_ground_truth(plot_a / "truth")
    ours = np.array([im.projection_center() for im in model.images.values()])
    true = np.array([truth[im.name].C for im in model.images.values()])
    scale, rotation, shift = similarity(true, ours)  # the world into the first's model
    to_model = Similarity(scale, rotation, shift)
    axes = np.array([got["axes"]["x"], got["axes"]["y"]])
    with rasterio.open(got["difference"]) as tif:
        compared = np.isfinite(tif.read(1))
        cell = abs(tif.transform.a)
        rows, cols = np.mgrid[0:tif.height, 0:tif.width]
        out = []
        for c in changes:
            x, y = axes @ to_model.points(np.array([[c.x, c.y, 0.0]]))[0]
            row, col = tif.index(x, y)
            disk = (rows - row) ** 2 + (cols - col) ** 2 <= (c.radius * scale / cell) ** 2
            if disk.any() and compared[disk].mean() >= 0.5:
                out.append(c)
    return out


def table(rows: list[dict]) -> None:
    print("| water | survey | route | frames | plan compared | registration (GSD) | "
          "gained (m³, vs truth compared) | lost (m³, vs truth compared) | changes compared | "
          "areas found | unchanged median (GSD) | spread (GSD) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        if "error" in r:
            print(f"| {r['water']} | {r['kind']} | {r['route']} | {r['frames']} | "
                  f"{r['error']} | | | | | | | |")
            continue

        def vs(ours: float, true: float) -> str:
            return f"{ours:.4f} ({100 * (ours / true - 1):+.1f}%)" if true else f"{ours:.4f}"

        print(f"| {r['water']} | {r['kind']} | {r['route']} | {r['frames']} | "
              f"{100 * r['first_compared']:.0f}% | {r['registration_gsd']:.2f} | "
              f"{vs(r['gained'], r['compared_gained'])} | {vs(r['lost'], r['compared_lost'])} "
              f"| {r['changes_compared']} | {r['regions']} "
              f"({r.get('regions_at_edge', '-')} at the edge) | "
              f"{r['unchanged_gsd']:+.2f} | "
              f"{r['spread_gsd']:.2f} |")


WATERS = ("clear", "coastal", "turbid")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", type=float, default=3.0)
    parser.add_argument("--water", nargs="+", default=list(WATERS), choices=WATERS)
    parser.add_argument("--routes", nargs="+", default=["markers", "features"])
    parser.add_argument("--changes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=7, help="the site's seed")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--rows", type=Path, default=results.path_of("change"))
    parser.add_argument("--work", type=Path, default=Path("change_work"))
    parser.add_argument("--textures", type=Path, default=ROOT / "data" / "samples" / "images")
    parser.add_argument("--table", action="store_true", help="print the rows in --rows")
    args = parser.parse_args()
    if args.table:
        table(results.read(args.rows))
        return
    size = ["--width", args.width, "--height", args.height]
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    first = _survey(work, "first", size, "--plot", args.plot, "--textures", args.textures,
                    "--markers", "--seed", args.seed)
    side = (first[0] / "truth" / "markers.csv").read_text().splitlines()[1].split(",")[4]
    if not (first[1] / "reports" / "scale.json").exists():
        _cli("scale", "-w", first[1], "--markers", "4X4_50", "--marker-size", side, "-q")
    rows = []
    for water in args.water:
        k = WATERS.index(water)  # each water's surveys the same whichever are run
        changed = _survey(work, f"changed-{water}", size, "--site", first[0], "--changes",
                          args.changes, "--path", "spiral", "--water", water, "--seed",
                          100 + k)
        same = _survey(work, f"unchanged-{water}", size, "--site", first[0], "--water", water,
                       "--seed", 200 + k)
        for route in args.routes:
            for kind, second in (("changed", changed), ("unchanged", same)):
                row = _row(first, second, route, water, kind) | {"plot_m": args.plot,
                                                                  "site_seed": args.seed}
                rows.append(results.append(args.rows, row))
                print(json.dumps(row), flush=True)
    table(rows)


if __name__ == "__main__":
    main()
