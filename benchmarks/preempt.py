"""Preempted and killed at survey scale: ``cmapsfm run`` on a simulated plot, stopped at random
points (SIGTERM with a grace period, as a batch scheduler preempts a job, or SIGKILL at once,
as the OOM killer does) and run again until it finishes, against one faultless run.

    python benchmarks/preempt.py [--frames 200] [--kills 4] [--seed 0] [--width 640
        --height 360] [--grace 30] [--work DIR] [--rows results/preempt.jsonl]

Each stop is drawn uniformly over what the faultless run's timeline has left (from 10% to
90% of it), alternating SIGTERM and SIGKILL, sent to the whole process group (the workers
too). Printed and written as one row: where each stop landed (the step that was running and
how long it had run, from the run's own stage lines, timed as they arrive), how the process
ended, whether any process of the group outlived it, and the work redone: every attempt's
time up to its stop, less the faultless run's, against what the steps running at the stops
had done by then (the most that resuming step by step may redo). A table gives each step's
seconds, faultless against all attempts together. The final model is held to the faultless
one's: the same images registered, its points and camera-centre error against the
simulation's truth beside the faultless run's.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import results
from bench_inputs import DATASETS

STEP = re.compile(r"^cmapsfm: (.+?): (started|done in ([\d.]+) s|stopped after ([\d.]+) s)$")


def _plot(work: Path, args) -> Path:
    from cmapsfm.core.executor import LocalExecutor
    from cmapsfm.core.options import SimulateOptions
    from cmapsfm.simulate.stage import simulate

    out = work / f"plot_{args.frames}_{args.width}x{args.height}"
    opts = SimulateOptions(output=str(out), frames=args.frames, water="clear",
                           textures=str(DATASETS / "strecha_fountain-P11" / "images"),
                           width=args.width, height=args.height)
    with LocalExecutor() as executor:
        print(f"plot: {simulate(out, opts, executor=executor).message()}", flush=True)
    return out


def _command(plot: Path, ws: Path) -> list[str]:
    return [sys.executable, "-m", "cmapsfm.cli", "run", str(plot / "images"), "-w", str(ws),
            "--camera-model", "OPENCV", "--json"]


def _timeline(lines: list[tuple[float, str]]) -> list[tuple[float, str, str]]:
    """The run's stage lines as (seconds since start, step, 'started'|'done'|'stopped')."""
    events = []
    for t, line in lines:
        m = STEP.match(line.strip())
        if m:
            events.append((t, m.group(1).strip(), m.group(2).split()[0]))
    return events


def _step_seconds(events: list[tuple[float, str, str]]) -> dict[str, float]:
    """Seconds each step ran, finished or not, by the clock of its own lines."""
    began, spent = {}, {}
    for t, name, what in events:
        if what == "started":
            began[name] = t
        elif name in began:
            spent[name] = spent.get(name, 0.0) + t - began.pop(name)
    return spent


def _where(events: list[tuple[float, str, str]], at: float) -> tuple[str | None, float, list]:
    """The innermost step open at ``at`` seconds, how long it had run, and the steps done."""
    open_steps, done = [], []
    for t, name, what in events:
        if t > at:
            break
        if what == "started":
            open_steps.append((name, t))
        else:
            open_steps = [s for s in open_steps if s[0] != name]
            done += [name] if what == "done" else []
    if not open_steps:
        return None, 0.0, done
    return open_steps[-1][0], at - open_steps[-1][1], done


def _attempt(cmd: list[str], log: Path, stop_after: float | None, how: str,
             grace: float) -> dict:
    """One run of ``cmd`` (stderr to ``log``, each line timed as it arrives), stopped
    ``stop_after`` seconds in by ``how`` sent to its whole process group."""
    lines: list[tuple[float, str]] = []
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)

    def read_stderr() -> None:
        with log.open("w") as f:
            for line in proc.stderr:
                lines.append((time.perf_counter() - start, line))
                f.write(line)

    reader = threading.Thread(target=read_stderr)
    reader.start()
    try:
        proc.wait(timeout=stop_after)
    except subprocess.TimeoutExpired:
        stopped = time.perf_counter() - start
        group = [proc.pid, *(c.pid for c in psutil.Process(proc.pid).children(True))]
        os.killpg(proc.pid, signal.SIGTERM if how == "SIGTERM" else signal.SIGKILL)
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            how += f", SIGKILL after {grace:.0f} s"
        reader.join()
        time.sleep(1.0)
        alive = [p for p in group if psutil.pid_exists(p)
                 and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        events = _timeline(lines)
        running, into, done = _where(events, stopped)
        return {"stopped_at": round(stopped, 1), "signal": how, "exit": proc.returncode,
                "stopped_in": running, "into_step_s": round(into, 1), "finished_steps": done,
                "outlived": len(alive), "seconds": time.perf_counter() - start,
                "step_seconds": _step_seconds(events)}
    reader.join()
    out, events = proc.stdout.read(), _timeline(lines)
    return {"exit": proc.returncode, "seconds": time.perf_counter() - start,
            "step_seconds": _step_seconds(events),
            "summary": json.loads(out.strip().splitlines()[-1]) if proc.returncode == 0
            else None}


def _accuracy(ws: Path, plot: Path) -> float | None:
    from cmapsfm.core.colmap import pycolmap
    from cmapsfm.model.groundtruth import accuracy, load_ground_truth

    scores = accuracy(pycolmap.Reconstruction(str(ws / "sparse" / "0")),
                      load_ground_truth(plot / "truth"))
    return scores.get("centre_error_median")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--kills", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--grace", type=float, default=30.0)
    parser.add_argument("--work", type=Path, default=Path("preempt_work"))
    parser.add_argument("--rows", type=Path, default=results.path_of("preempt"))
    args = parser.parse_args()
    work = args.work.resolve()
    plot = _plot(work, args)
    for ws in ("faultless", "stopped"):
        shutil.rmtree(work / ws, ignore_errors=True)
    ref = _attempt(_command(plot, work / "faultless"), work / "faultless.log", None, "", 0)
    if ref["exit"] != 0:
        raise SystemExit(f"the faultless run failed (exit {ref['exit']}): {work}/faultless.log")
    total, rng = ref["seconds"], random.Random(args.seed)
    print(f"faultless: {total:.0f} s", flush=True)
    attempts, left = [], total
    for k in range(args.kills + 1):
        how = "SIGTERM" if k % 2 == 0 else "SIGKILL"
        stop_after = rng.uniform(0.1, 0.9) * left if k < args.kills else None
        got = _attempt(_command(plot, work / "stopped"), work / f"attempt{k}.log",
                       stop_after, how, args.grace)
        attempts.append(got)
        if "stopped_at" not in got:
            break
        print(f"stop {k + 1}: {how} at {got['stopped_at']:.0f} s, in {got['stopped_in']} "
              f"({got['into_step_s']:.0f} s into it), exit {got['exit']}, "
              f"{got['outlived']} process(es) outlived it", flush=True)
        # what the faultless timeline has left once the steps finished so far are skipped
        left = max(total - sum(ref["step_seconds"].get(s, 0.0) for s in got["finished_steps"]),
                   0.2 * total)
    last = attempts[-1]
    if last["exit"] != 0:
        raise SystemExit(f"the last run failed (exit {last['exit']}): {work}")
    print(_table(ref, attempts), flush=True)
    results.append(args.rows, _row(args, plot, work, ref, attempts))


def _table(ref: dict, attempts: list[dict]) -> str:
    """Seconds per step: the faultless run's against all attempts' together."""
    steps = list(ref["step_seconds"])
    for a in attempts:
        steps += [s for s in a["step_seconds"] if s not in steps]
    lines = [f"{'step':<40} {'faultless s':>12} {'all attempts s':>15} {'extra s':>8}"]
    for s in steps:
        one = ref["step_seconds"].get(s, 0.0)
        every = sum(a["step_seconds"].get(s, 0.0) for a in attempts)
        lines.append(f"{s:<40} {one:>12.1f} {every:>15.1f} {every - one:>8.1f}")
    return "\n".join(lines)


def _row(args, plot: Path, work: Path, ref: dict, attempts: list[dict]) -> dict:
    """The result row. Work redone is every attempt's time up to its stop (the shutdown after
    a signal is not work) less the faultless run's, against what the steps running at the
    stops had done by then: the most that resuming at step granularity may redo."""
    stops, last = attempts[:-1], attempts[-1]
    worked = sum(s["stopped_at"] for s in stops) + last["seconds"]
    redone = worked - ref["seconds"]
    at_risk = sum(s["into_step_s"] for s in stops)
    a, b = ref["summary"], last["summary"]
    row = {"frames": args.frames, "size": f"{args.width}x{args.height}", "seed": args.seed,
           "faultless_s": round(ref["seconds"], 1), "worked_s": round(worked, 1),
           "redone_s": round(redone, 1), "redone_share": round(redone / ref["seconds"], 3),
           "running_steps_s": round(at_risk, 1),
           "stops": [{k: v for k, v in s.items() if k not in ("finished_steps", "step_seconds")}
                     for s in stops],
           "faultless": {"registered": a["registered_images"], "points": a["points3D"],
                         "centre_error_m": _accuracy(work / "faultless", plot)},
           "stopped": {"registered": b["registered_images"], "points": b["points3D"],
                       "centre_error_m": _accuracy(work / "stopped", plot)}}
    print(f"redone {redone:.0f} s of a {ref['seconds']:.0f} s run "
          f"({100 * row['redone_share']:.1f}%); the steps running at the {len(stops)} stops "
          f"had run {at_risk:.0f} s", flush=True)
    print(json.dumps(row, indent=1, default=str))
    return row


if __name__ == "__main__":
    main()
