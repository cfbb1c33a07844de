"""A reef plot at the size users bring: ``cmapsfm simulate`` lawnmower surveys of 250 to 2,000
frames, clear and murky, each reconstructed by four pipelines against the truth.

    python benchmarks/reef_plot.py [--frames 250 500 1000 2000] [--water clear turbid]
        [--pipelines cmapsfm plain global hierarchical clustered incremental covering]
        [--rows results/reef_plot.jsonl]
        [--work DIR] [--textures DIR] [--limit 7200] [--width 1280 --height 720]
        [--camera-model SIMPLE_RADIAL] [--table]

- ``cmapsfm``: ``run`` with its defaults (``--camera-model`` aside).
- ``plain``: plain pycolmap: cameras grouped as cmapsfm groups them, SIFT with COLMAP's
  defaults, sequential pairs (10 neighbours) plus COLMAP's loop detection through the
  vocabulary tree cmapsfm's run built (none if cmapsfm has not run: sequential alone),
  incremental mapping.
- ``global``: pycolmap's ``global_mapping`` (the GLOMAP route) on plain's matched database.
- ``hierarchical``: ``pycolmap.hierarchical_mapping`` (COLMAP's clustered mapper), likewise.
  These two report their own mapping plus plain's features and matching.
- ``clustered``, ``incremental``, ``covering``: cmapsfm's matched database mapped again by
  cmapsfm's own mapper (``--mapper clustered``: clusters on a local pool of one worker a core;
  ``incremental``: COLMAP's incremental mapper on every core; ``covering``: that mapper with
  ``--global-ba-points covering``); they report their mapping plus cmapsfm's other stages, so
  the mapping defaults can be set by what mapping costs at each size.

Each pipeline runs in a child process whose tree is sampled twice a second (peak memory, CPU
seconds: ``scale.measure_command``); past ``--limit`` seconds it is killed and its row says
where it stood. Each row is appended to ``--rows`` when it ends and the rows already there
are kept, so the table grows over several sittings; the plots are kept in ``--work``.
Accuracy: the largest model's median camera-centre error after a similarity to the true
cameras, as a fraction of the plot's diagonal.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import results
from bench_inputs import DATASETS
from scale import measure_command

PIPELINES = ("cmapsfm", "plain", "global", "hierarchical", "clustered", "incremental",
             "covering")


def _stage(out: Path, name: str) -> None:
    """Note the stage a pipeline is in (read back when it is stopped at the limit)."""
    (out / "stage.txt").write_text(name)


def _plot(work: Path, frames: int, water: str, args) -> Path:
    """The simulated survey (made once; a rerun only finishes its missing frames)."""
    from cmapsfm.core.executor import LocalExecutor
    from cmapsfm.core.options import SimulateOptions
    from cmapsfm.simulate.stage import simulate

    out = work / f"{water}_{frames}_{args.width}x{args.height}"
    opts = SimulateOptions(output=str(out), frames=frames, water=water, markers=True,
                           textures=str(args.textures), width=args.width, height=args.height)
    with LocalExecutor() as executor:
        result = simulate(out, opts, executor=executor)
    print(f"plot: {result.message()}", flush=True)
    return out


def _accuracy(model_dir: Path | None, plot: Path) -> dict:
    import numpy as np

    from cmapsfm.core.colmap import pycolmap
    from cmapsfm.model.groundtruth import accuracy, load_ground_truth

    if model_dir is None:
        return {}
    survey = json.loads((plot / "truth" / "survey.json").read_text())
    x_min, y_min, x_max, y_max = survey["plot"]
    diagonal = math.hypot(x_max - x_min, max(y_max - y_min, 0.0))
    scores = accuracy(pycolmap.Reconstruction(str(model_dir)), load_ground_truth(
        plot / "truth"))
    if "centre_error_median" not in scores:
        return {}
    return {"centre_error_of_diagonal": float(np.round(scores["centre_error_median"]
                                                       / diagonal, 6)),
            "rotation_error_deg": scores["rotation_error_median_deg"]}


def _run_cmapsfm(plot: Path, out: Path, camera_model: str) -> dict:
    from scale import cmapsfm

    from cmapsfm.core.options import ReconstructOptions
    from cmapsfm.pipeline import PipelineOptions

    _stage(out, "run")
    row = cmapsfm(plot / "images", out, PipelineOptions(
        reconstruct=ReconstructOptions(camera_model=camera_model)))
    return {**row, **_accuracy(out / "ws" / "sparse" / "0", plot)}


def _run_plain(plot: Path, out: Path, camera_model: str) -> dict:
    from reconstruct import plain_pycolmap

    from cmapsfm.core.options import ReconstructOptions

    tree = out.parent / "cmapsfm" / "ws" / "vocab_tree.bin"
    _stage(out, "features, matching, mapping")
    _, r = plain_pycolmap(plot / "images", out, ReconstructOptions(
        matcher="sequential", sequential_overlap=10, camera_model=camera_model),
        loop_tree=tree if tree.exists() else None)
    best = _largest(out / "sparse")
    return {"stages": r["stages"], "pairs": r["pairs"], "registered": r["registered"],
            "models": len(r["models"]), "points": r["points3D"],
            "loop_tree": tree.exists(), **_accuracy(best, plot)}


def _run_mapper(kind: str, plot: Path, out: Path) -> dict:
    """``global_mapping`` or ``hierarchical_mapping`` on plain's matched database."""
    from reconstruct import _stage_clock

    from cmapsfm.core.colmap import pycolmap
    from cmapsfm.core.executor import resolve_jobs

    plain = out.parent / "plain"
    if not (plain / "row.json").exists():
        raise SystemExit(f"{kind} needs plain's matched database: run plain first")
    shutil.copy2(plain / "database.db", out / "database.db")
    _stage(out, "mapping")
    lap = _stage_clock()
    (out / "sparse").mkdir(exist_ok=True)
    if kind == "global":
        options = pycolmap.GlobalPipelineOptions()
        options.num_threads = resolve_jobs(0)
        models = pycolmap.global_mapping(out / "database.db", plot / "images", out / "sparse",
                                         options)
    else:
        options = pycolmap.HierarchicalPipelineOptions()
        options.num_workers = resolve_jobs(0)
        models = pycolmap.hierarchical_mapping(out / "database.db", plot / "images",
                                               out / "sparse", options)
    mapping = lap()
    best = max(models.values(), key=lambda m: m.num_reg_images()) if models else None
    if best is not None:
        (out / "best").mkdir()
        best.write(str(out / "best"))
    return _mapping_row(plain, mapping, len(models), best, out / "best", plot)


def _mapping_row(shared_run: Path, mapping: dict, models: int, best, best_dir: Path,
                 plot: Path) -> dict:
    """The row of a mapper run on another pipeline's database (``shared_run``): that run's
    other stages with this ``mapping``, and the largest model ``best`` (in ``best_dir``)."""
    shared = json.loads((shared_run / "row.json").read_text())
    stages = {k: v for k, v in shared["stages"].items() if k != "mapping"}
    stages["mapping"] = mapping
    return {"stages": stages, "pairs": shared["pairs"],
            "registered": best.num_reg_images() if best else 0, "models": models,
            "points": best.num_points3D() if best else 0,
            "shared_seconds": sum(v["seconds"] for v in stages.values() if v is not mapping),
            "shared_cpu": sum(v.get("cpu_seconds", 0.0) for v in stages.values()
                              if v is not mapping),
            **_accuracy(best_dir if best else None, plot)}


def _run_remap(pipeline: str, plot: Path, out: Path, camera_model: str) -> dict:
    """cmapsfm's matched database mapped again by cmapsfm's mapper as ``pipeline`` says."""
    import sqlite3

    from reconstruct import _stage_clock

    from cmapsfm.core.executor import LocalExecutor, resolve_jobs
    from cmapsfm.core.options import ReconstructOptions
    from cmapsfm.core.workspace import ModelPaths
    from cmapsfm.sfm.mapping import map_sparse

    built = out.parent / "cmapsfm"
    if not (built / "row.json").exists():
        raise SystemExit(f"{pipeline} needs cmapsfm's matched database: run cmapsfm first")
    with sqlite3.connect(built / "ws" / "database.db") as src, \
            sqlite3.connect(out / "database.db") as dst:
        src.backup(dst)  # with what the write-ahead log holds
    paths = ModelPaths(out, (plot / "images",))
    opts = ReconstructOptions(
        camera_model=camera_model, mapper="clustered" if pipeline == "clustered" else
        "incremental", global_ba_points="covering" if pipeline == "covering" else "all")
    images = len(list((plot / "images").iterdir()))
    _stage(out, "mapping")
    lap = _stage_clock()
    with LocalExecutor() as executor:
        models = map_sparse(paths, plot / "images", opts, resolve_jobs(0), images,
                            executor=executor).models
    return _mapping_row(built, lap(), len(models), models[0] if models else None,
                        paths.model_dir(0), plot)


def _largest(sparse: Path) -> Path | None:
    from cmapsfm.core.colmap import pycolmap

    models = [d for d in sparse.iterdir() if d.is_dir()] if sparse.is_dir() else []
    return max(models, key=lambda d: pycolmap.Reconstruction(str(d)).num_reg_images(),
               default=None)


def _one(pipeline: str, plot: Path, out: Path, camera_model: str) -> None:
    from cmapsfm.core.colmap import quiet_logs

    quiet_logs()
    start, cpu = time.perf_counter(), time.process_time()
    if pipeline == "cmapsfm":
        row = _run_cmapsfm(plot, out, camera_model)
    elif pipeline == "plain":
        row = _run_plain(plot, out, camera_model)
    elif pipeline in ("clustered", "incremental", "covering"):
        row = _run_remap(pipeline, plot, out, camera_model)
    else:
        row = _run_mapper(pipeline, plot, out)
    row.update(wall=time.perf_counter() - start + row.pop("shared_seconds", 0.0),
               cpu=time.process_time() - cpu)
    (out / "row.json").write_text(json.dumps(row, default=str))
    print(json.dumps(row, default=str))


def table(rows: list[dict]) -> None:
    print("\n| frames | water | pipeline | wall s | CPU s | peak MB | pairs | registered | "
          "models | points | centre error / diagonal | rotation error deg | / plain wall |")
    print("|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    by = {(r["frames"], r["water"], r["pipeline"]): r for r in rows}
    for r in rows:
        head = f"| {r['frames']} | {r['water']} | {r['pipeline']} |"
        if "wall" not in r:
            why = (f"unfinished after {r['unfinished']} s, in {r.get('stood_at', '?')}"
                   if "unfinished" in r else f"failed (exit {r.get('failed')})")
            print(f"{head} {why} | | {r.get('peak_mb', 0):,.0f} |")
            continue
        base = by.get((r["frames"], r["water"], "plain"))
        ratio = f"{r['wall'] / base['wall']:.2f}x" if base and "wall" in base else ""
        err = r.get("centre_error_of_diagonal")
        print(f"{head} {r['wall']:.0f} | {r['cpu']:.0f} | {r['peak_mb']:,.0f} | "
              f"{r['pairs']:,} | {r['registered']}/{r['frames']} | {r['models']} | "
              f"{r['points']:,} | {'' if err is None else f'{err:.4%}'} | "
              f"{r.get('rotation_error_deg', '')} | {ratio} |")
    sizes = sorted({r["frames"] for r in rows})
    if len(sizes) > 1:
        print("\n| water | pipeline | " + " | ".join(
            f"growth exponent {a} -> {b}" for a, b in zip(sizes, sizes[1:])) + " |")
        print("|---|---|" + "---:|" * (len(sizes) - 1))
        for water in sorted({r["water"] for r in rows}):
            for pipeline in PIPELINES:
                if sum((f, water, pipeline) in by for f in sizes) < 2:
                    continue
                cells = []
                for a, b in zip(sizes, sizes[1:]):
                    ra, rb = by.get((a, water, pipeline)), by.get((b, water, pipeline))
                    ok = ra and rb and "wall" in ra and "wall" in rb
                    cells.append(f"{math.log(rb['wall'] / ra['wall']) / math.log(b / a):.2f}"
                                 if ok else "-")
                print(f"| {water} | {pipeline} | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[250, 500, 1000, 2000])
    parser.add_argument("--water", nargs="+", default=["clear", "turbid"])
    parser.add_argument("--pipelines", nargs="+", choices=PIPELINES, default=list(PIPELINES))
    parser.add_argument("--rows", type=Path, default=results.path_of("reef_plot"))
    parser.add_argument("--work", type=Path, default=Path("reef_work"))
    parser.add_argument("--textures", type=Path,
                        default=DATASETS / "strecha_fountain-P11" / "images")
    parser.add_argument("--limit", type=float, default=7200.0)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--camera-model", default="SIMPLE_RADIAL")
    parser.add_argument("--table", action="store_true",
                        help="only print the table of the rows file's rows")
    parser.add_argument("--one", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        _one(args.one[0], Path(args.one[1]), Path(args.one[2]), args.one[3])
        return
    rows = results.read(args.rows)
    # a failed row is tried again, and so is one stopped at a shorter limit than this one
    rows = [r for r in rows if "failed" not in r
            and r.get("unfinished", args.limit) >= args.limit]
    done = {(r["frames"], r["water"], r["pipeline"], r["size"], r["camera_model"])
            for r in rows}
    size = f"{args.width}x{args.height}"
    for frames in [] if args.table else args.frames:
        for water in args.water:
            plot = _plot(args.work.resolve(), frames, water, args)
            for pipeline in args.pipelines:
                if (frames, water, pipeline, size, args.camera_model) in done:
                    continue
                out = plot.parent / "runs" / f"{plot.name}_{args.camera_model}" / pipeline
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir(parents=True)
                row = {"frames": frames, "water": water, "pipeline": pipeline, "size": size,
                       "camera_model": args.camera_model, **measure_command(
                           [sys.executable, __file__, "--one", pipeline, str(plot), str(out),
                            args.camera_model], args.limit)}
                if "unfinished" in row:
                    row["stood_at"] = (out / "stage.txt").read_text()
                if "shared_cpu" in row:  # a mapper alone: the tree's CPU is its mapping's
                    row["stages"]["mapping"]["cpu_seconds"] = row["cpu"]
                    row["cpu"] += row.pop("shared_cpu")
                rows.append(results.append(args.rows, row))
                print(f"{frames} frames, {water}, {pipeline}: " + json.dumps(
                    {k: row.get(k) for k in ("wall", "registered", "models", "points",
                                             "centre_error_of_diagonal", "peak_mb")},
                    default=str), flush=True)
    table(sorted((r for r in rows if r["size"] == size and r["camera_model"] == args.camera_model),
                 key=lambda r: (r["frames"], r["water"], PIPELINES.index(r["pipeline"]))))


if __name__ == "__main__":
    main()
