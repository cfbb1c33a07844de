"""A survey's cost as it grows: the whole ``cmapsfm run`` (defaults) against plain pycolmap's
sequential pipeline, per stage, on every 4th, every 2nd and every frame of ``subvo_full``
(55, 110 and 220 frames).

    python benchmarks/scale.py [--steps 4 2 1] [--pipelines plain cmapsfm]
                               [--dataset subvo_full] [--rows rows.jsonl]

Each pipeline runs in a process of its own; the parent samples the resident memory and CPU time
of that process and every process it starts (workers included) twice a second, so the peak and
the CPU seconds are the whole tree's. Plain pycolmap: cameras as cmapsfm groups them, SIFT on
the original files with COLMAP's defaults, sequential matching (10 neighbours and the quadratic
ones, COLMAP's default), incremental mapping, one thread per core. cmapsfm: ``run`` with its
defaults (enhance, the race, reconstruct with ``--matcher auto``, repairs, the report page).
Per stage: wall and CPU seconds (CPU where the stage records it), pairs matched, registered
frames, models, points, peak memory; then each stage's growth exponent (log time ratio / log
size ratio) and the whole run's. ``--rows`` keeps each finished row as a JSON line (and reads
the ones already there, so a stopped benchmark goes on where it was). Mapping on 1,000 and
2,000 synthetic views with known cameras: ``scale_mapping.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench_inputs import DATASETS, every_nth

PIPELINES = ("plain", "cmapsfm")


def _cpu() -> float:
    """CPU seconds of this process and of its children that have ended."""
    own, children = (resource.getrusage(who) for who in (resource.RUSAGE_SELF,
                                                         resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def plain(images: Path, out: Path) -> dict:
    """Plain pycolmap: features, sequential matching, incremental mapping; seconds per stage."""
    from reconstruct import plain_pycolmap

    from cmapsfm.core.options import ReconstructOptions

    _, r = plain_pycolmap(images, out, ReconstructOptions(matcher="sequential",
                                                          sequential_overlap=10))
    return {"stages": r["stages"], "pairs": r["pairs"], "registered": r["registered"],
            "models": len(r["models"]), "points": r["points3D"]}


def cmapsfm(images: Path, out: Path, opts=None) -> dict:
    """``run`` with its defaults (or ``opts``, a ``PipelineOptions``); seconds per stage as
    the run records them."""
    from reconstruct import pairs_tried

    from cmapsfm.core.workspace import Workspace
    from cmapsfm.model.report import load_report
    from cmapsfm.pipeline import PipelineOptions, run

    ws = Workspace.create(out / "ws", images)
    result = run(ws, opts or PipelineOptions())
    r = result.reconstruction.report
    stages = {"enhance": {"seconds": result.enhanced.seconds},
              "race": {"seconds": result.selection.seconds}}
    # Each stage over every build: the kept one and the one the originals check made.
    builds = [r, *(load_report(ws.checked_models(v)) for v in ws.checked_variants())]
    for build in filter(None, builds):
        for k, v in (build.spent or build.stages).items():
            total = stages.setdefault(k, {"seconds": 0.0, "cpu_seconds": 0.0})
            total["seconds"] += v["seconds"]
            total["cpu_seconds"] += v.get("cpu_seconds") or 0.0
    stages["page"] = {"seconds": result.page.seconds}
    return {"stages": stages, "pairs": pairs_tried(ws.database_path),
            "registered": r.registered_images, "models": len(r.models), "points": r.points3D,
            "variant": r.variant,
            "pairing": r.pairs, "repaired": [a.method for a in r.repair if a.kept]}


def _one(pipeline: str, images: Path, out: Path) -> None:
    from cmapsfm.core.colmap import quiet_logs

    quiet_logs()
    start, cpu = time.perf_counter(), _cpu()
    row = {"plain": plain, "cmapsfm": cmapsfm}[pipeline](images, out)
    row.update(wall=time.perf_counter() - start, cpu=_cpu() - cpu)
    print(json.dumps(row, default=str))


def _tree(pid: int) -> list:
    import psutil

    try:
        root = psutil.Process(pid)
        return [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def measure(pipeline: str, images: Path, out: Path) -> dict:
    """One pipeline on ``images`` in a child process (:func:`measure_command`)."""
    return measure_command([sys.executable, __file__, "--one", pipeline, str(images),
                            str(out)])


def measure_command(command: list[str], limit: float | None = None) -> dict:
    """Run ``command`` (which prints its row as its last JSON line) with its process tree's
    peak memory and CPU time: each process's own CPU seconds as last sampled (workers
    included, whether they ended before the run or not), summed. Past ``limit`` seconds the
    tree is killed and the row says ``unfinished``."""
    import psutil

    child = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    peak, cpu, start = [0.0], {}, time.perf_counter()
    killed = [False]

    def sample() -> None:
        while child.poll() is None:
            rss = 0
            tree = _tree(child.pid)
            for p in tree:
                try:
                    with p.oneshot():
                        rss += p.memory_info().rss
                        times = p.cpu_times()
                        cpu[(p.pid, p.create_time())] = times.user + times.system
                except psutil.NoSuchProcess:
                    pass
            peak[0] = max(peak[0], rss / 2**20)
            if limit and time.perf_counter() - start > limit and not killed[0]:
                killed[0] = True
                for p in reversed(tree):
                    try:
                        p.kill()
                    except psutil.NoSuchProcess:
                        pass
            time.sleep(0.5)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    stdout, _ = child.communicate()
    sampler.join()
    if killed[0]:
        return {"unfinished": round(time.perf_counter() - start), "peak_mb": peak[0],
                "cpu": sum(cpu.values())}
    if child.returncode != 0:
        return {"failed": child.returncode, "peak_mb": peak[0]}
    row = json.loads(stdout.strip().splitlines()[-1])
    row["peak_mb"] = peak[0]
    row["cpu"] = max(row["cpu"], sum(cpu.values()))
    return row


def _exponent(a: float, b: float, size_a: int, size_b: int) -> str:
    return f"{math.log(b / a) / math.log(size_b / size_a):.2f}" if a > 0 and b > 0 else "-"


def table(rows: list[dict]) -> None:
    """The per-stage table, the whole-run comparison and the growth exponents."""
    print("\n| frames | pipeline | stage | wall s | CPU s |")
    print("|---:|---|---|---:|---:|")
    for r in rows:
        for stage, v in r.get("stages", {}).items():
            cpu = f"{v['cpu_seconds']:.0f}" if v.get("cpu_seconds") else ""
            print(f"| {r['frames']} | {r['pipeline']} | {stage} | {v['seconds']:.0f} | {cpu} |")
    print("\n| frames | pipeline | wall s | CPU s | peak MB (all processes) | pairs tried | "
          "registered | models | points | cmapsfm / plain wall |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    by = {(r["frames"], r["pipeline"]): r for r in rows}
    for r in rows:
        if "failed" in r:
            print(f"| {r['frames']} | {r['pipeline']} | failed (exit {r['failed']}) |")
            continue
        base = by.get((r["frames"], "plain"))
        ratio = (f"{r['wall'] / base['wall']:.2f}x"
                 if r["pipeline"] == "cmapsfm" and base and "wall" in base else "")
        print(f"| {r['frames']} | {r['pipeline']} | {r['wall']:.0f} | {r['cpu']:.0f} | "
              f"{r['peak_mb']:,.0f} | {r['pairs']:,} | {r['registered']}/{r['frames']} | "
              f"{r['models']} | {r['points']:,} | {ratio} |")
    spans = _spans(rows)
    print("\n| pipeline | stage | " + " | ".join(f"{a} -> {b}" for a, b in spans) + " |")
    print("|---|---|" + "---:|" * len(spans))
    for pipeline in PIPELINES:
        mine = [r for r in rows if r["pipeline"] == pipeline and "wall" in r]
        stages = list(dict.fromkeys(s for r in mine for s in r["stages"])) + ["whole run"]
        for stage in stages:
            cells = []
            for a, b in spans:
                ra, rb = by.get((a, pipeline)), by.get((b, pipeline))
                if not ra or not rb or "wall" not in ra or "wall" not in rb:
                    cells.append("-")
                    continue
                ta, tb = ((ra["wall"], rb["wall"]) if stage == "whole run" else
                          (ra["stages"].get(stage, {}).get("seconds", 0),
                           rb["stages"].get(stage, {}).get("seconds", 0)))
                cells.append(_exponent(ta, tb, a, b))
            print(f"| {pipeline} | {stage} | " + " | ".join(cells) + " |")


def _spans(rows: list[dict]) -> list[tuple[int, int]]:
    sizes = sorted({r["frames"] for r in rows})
    spans = list(zip(sizes, sizes[1:]))
    return spans + ([(sizes[0], sizes[-1])] if len(sizes) > 2 else [])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="subvo_full")
    parser.add_argument("--steps", type=int, nargs="+", default=[4, 2, 1])
    parser.add_argument("--pipelines", nargs="+", choices=PIPELINES, default=list(PIPELINES))
    parser.add_argument("--rows", type=Path, help="JSON lines of finished rows (read and added)")
    parser.add_argument("--one", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        _one(args.one[0], Path(args.one[1]), Path(args.one[2]))
        return
    source = DATASETS / args.dataset / "images"
    rows = ([json.loads(line) for line in args.rows.read_text().splitlines() if line.strip()]
            if args.rows and args.rows.exists() else [])
    done = {(r["step"], r["pipeline"]) for r in rows}
    with tempfile.TemporaryDirectory() as tmp:
        for step in args.steps:
            images = every_nth(source, step, Path(tmp) / f"every_{step}" / "images")
            frames = len(list(images.iterdir()))
            for pipeline in args.pipelines:
                if (step, pipeline) in done:
                    continue
                out = Path(tmp) / f"every_{step}" / pipeline
                out.mkdir()
                row = {"step": step, "frames": frames, "pipeline": pipeline,
                       **measure(pipeline, images, out)}
                rows.append(row)
                if args.rows:
                    with args.rows.open("a") as f:
                        f.write(json.dumps(row, default=str) + "\n")
                print(f"{frames} frames, {pipeline}: " + (
                    f"{row['wall']:.0f} s, {row['registered']}/{frames}, {row['points']:,} "
                    f"points, {row['pairs']:,} pairs, peak {row['peak_mb']:,.0f} MB"
                    if "wall" in row else f"failed (exit {row['failed']})"), flush=True)
    print(f"\n{args.dataset}, every {', '.join(map(str, args.steps))} frame(s)")
    table(sorted(rows, key=lambda r: (r["frames"], PIPELINES.index(r["pipeline"]))))


if __name__ == "__main__":
    main()
