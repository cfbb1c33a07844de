"""Write the table of today's figures at the top of ``docs/performance.md`` from the benchmarks'
result files (``benchmarks/results/*.jsonl``), one row per target of the open issues.

    python docs/make_performance.py           # rewrite the table in place
    python docs/make_performance.py --check   # exit 1 when the page's table is not the files'

Each target reads the latest rows that measure it. A target no result file holds a row for
says so and names the benchmark that would measure it; nothing is typed in by hand. A row's
date is its own stamp (``benchmarks/results.py``) or, for rows written before the stamp, the
day of the commit that added it; a row marked ``contended`` shared the machine with other
work.
"""

from __future__ import annotations

import argparse
import datetime
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import results  # noqa: E402

PAGE = ROOT / "docs" / "performance.md"
BEGIN, END = "<!-- targets: begin -->", "<!-- targets: end -->"


@dataclass
class Figure:
    """Today's figure for one target: the text, whether it is met, and the rows behind it."""

    text: str
    met: bool | None  # None: measured in part, or not at all
    rows: list[dict]


@dataclass(frozen=True)
class Target:
    issue: int
    target: str
    benchmark: str  # the command that measures it
    results: str  # the results file's name
    figure: Callable[[list[dict]], Figure | None]


# -- reading rows --------------------------------------------------------------------------------
def _dates(name: str) -> list[str]:
    """The day each line of ``name``'s file was committed (today for lines not yet committed)."""
    path = results.path_of(name)
    done = subprocess.run(["git", "-C", str(ROOT), "blame", "--line-porcelain", "--",
                           str(path.relative_to(ROOT))], capture_output=True, text=True)
    days, today = [], results.today()
    for line in done.stdout.splitlines():
        if line.startswith("committer-time "):
            stamp = datetime.datetime.fromtimestamp(int(line.split()[1]), datetime.timezone.utc)
            days.append(stamp.date().isoformat())
        elif line.startswith("committer Not Committed Yet"):
            days.append(today)
    return days


def rows_of(name: str) -> list[dict]:
    rows = results.read(results.path_of(name))
    days = _dates(name)
    for k, row in enumerate(rows):
        row.setdefault("date", days[k] if k < len(days) else results.today())
    return rows


def _latest(rows: list[dict], **match) -> dict | None:
    found = [r for r in rows if all(r.get(k) == v for k, v in match.items())
             and "failed" not in r and "unfinished" not in r]
    return found[-1] if found else None


# -- the targets -----------------------------------------------------------------------------
def _reef(frames: int, pipeline: str = "cmapsfm", water: str = "clear"):
    return lambda rows: _latest(rows, frames=frames, pipeline=pipeline, water=water,
                                camera_model="OPENCV")


def reef_whole(rows):
    r = _reef(1000)(rows)
    return r and Figure(f"{r['registered']}/{r['frames']} in {r['models']} model(s)",
                        r["registered"] == r["frames"] and r["models"] == 1, [r])


def reef_accuracy(rows):
    r = _reef(1000)(rows)
    return r and Figure(f"{100 * r['centre_error_of_diagonal']:.4f}% of the diagonal",
                        r["centre_error_of_diagonal"] <= 0.001, [r])


def _against(other: str, bound: float, points: bool):
    def figure(rows):
        r, o = _reef(1000)(rows), _reef(1000, other)(rows)
        if not (r and o):
            return None
        ratio = r["wall"] / o["wall"]
        met = ratio <= bound and (not points or r["points"] >= o["points"])
        text = f"{ratio:.2f}x {other}'s wall ({r['wall']:.0f} s / {o['wall']:.0f} s)"
        if points:
            text += f", {r['points']:,} points against {o['points']:,}"
        return Figure(text, met, [r, o])
    return figure


def reef_memory(rows):
    r = _reef(1000)(rows)
    return r and Figure(f"{r['peak_mb'] / 1024:.1f} GB", r["peak_mb"] < 8 * 1024, [r])


def reef_growth(rows):
    a, b = _reef(250)(rows), _reef(1000)(rows)
    if not (a and b):
        return None
    wall = math.log(b["wall"] / a["wall"]) / math.log(4)
    cpu = math.log(b["cpu"] / a["cpu"]) / math.log(4)
    return Figure(f"{wall:.2f} in wall time, {cpu:.2f} in CPU time", wall <= 1.1, [a, b])


def reef_murky(rows):
    """Every size measured in the first murky water where plain pycolmap fails at 250 frames."""
    for water in ("turbid", "coastal"):
        found = [(r, p) for n in (250, 500, 1000, 2000)
                 if (r := _reef(n, water=water)(rows)) and (p := _reef(n, "plain", water)(rows))]
        hard = [(r, p) for r, p in found
                if p["registered"] <= 0.8 * p["frames"] or p["models"] > 1]
        if hard and hard[0][0]["frames"] == 250:
            text = f"{water}, " + "; ".join(
                f"{r['frames']} frames: {r['registered']}/{r['frames']} in {r['models']} "
                f"model(s), plain {p['registered']}/{p['frames']} in {p['models']}"
                for r, p in hard)
            met = all(r["registered"] == r["frames"] and r["models"] == 1 for r, _ in hard)
            return Figure(text, met, [row for pair in hard for row in pair])
    return None


def hopeless(rows):
    clips = {c: _latest(rows, clip=c) for c in ("tiles", "turning", "still", "moving")}
    found = [r for r in clips.values() if r]
    if not found:
        return None
    text = ", ".join(f"{r['clip']} {r['ratio']:.2f}x" + ("" if r["said_no"] else
                                                        " (a model kept, not a no)")
                     for r in found)
    met = all(r["said_no"] and r["ratio"] <= 1.0 for r in found) and bool(clips["moving"])
    return Figure(text, met, found)


def run_small(rows):
    found = {}
    for r in rows:
        if r["frames"] <= 110:
            found[(r["dataset"], r["frames"], r["gap"], r["overlap"], r["plain_overlap"])] = r
    if not found:
        return None
    worst = max(found.values(), key=lambda r: r["ratio"])
    fewer = [r for r in found.values() if r["registered"] < r["plain_registered"]
             or r["points"] < r["plain_points"]]
    text = (f"{len(found)} set(s), up to {worst['ratio']:.2f}x ({worst['dataset']}, "
            f"{worst['frames']} frames)" + (f"; fewer than plain on {len(fewer)}" if fewer else ""))
    return Figure(text, False if worst["ratio"] > 1.3 or fewer else None, list(found.values()))


def _latest_survey(rows):
    """The latest row of each water, survey and route: a water run again replaces its own."""
    return list({(r["water"], r["kind"], r["route"]): r for r in rows}.values())


def change_registration(rows):
    rows = _latest_survey(rows)
    if not rows:
        return None
    worst = max(rows, key=lambda r: r["registration_gsd"])
    return Figure(f"at most {worst['registration_gsd']:.2f} GSD over {len(rows)} registrations",
                  worst["registration_gsd"] <= 2.0, rows)


def change_volume(rows):
    changed = [r for r in _latest_survey(rows) if r["kind"] == "changed"]
    if not changed:
        return None
    errors = {(r["water"], r["route"]): max(abs(r["gained"] / r["compared_gained"] - 1),
                                            abs(r["lost"] / r["compared_lost"] - 1))
              for r in changed}
    missed = sorted({w for (w, _), e in errors.items() if e > 0.10})
    text = (f"within {100 * max(e for (w, _), e in errors.items() if w not in missed):.0f}% "
            f"in {', '.join(sorted({w for w, _ in errors} - set(missed)))} water")
    if missed:
        text += f"; {', '.join(missed)}: up to {100 * max(errors.values()):.0f}% off"
    return Figure(text, not missed, changed)


def change_unchanged(rows):
    same = [r for r in _latest_survey(rows) if r["kind"] == "unchanged"]
    if not same:
        return None
    worst = max(same, key=lambda r: abs(r["unchanged_gsd"]))
    waters = sorted({r["water"] for r in same})
    found = {w: [r for r in same if r["water"] == w and r["regions"]] for w in waters}
    text = f"median at most {abs(worst['unchanged_gsd']):.2f} GSD; changes reported: " + \
        ", ".join(f"{w} " + (f"{max(r['regions'] for r in f)} areas, "
                             f"{max(r['gained'] + r['lost'] for r in f):.4f} m3" if f else "none")
                  for w, f in found.items())
    return Figure(text, abs(worst["unchanged_gsd"]) <= 1.0 and not any(found.values()), same)


def _within_half_again(ratio: float) -> bool:
    return 1 / 1.5 <= ratio <= 1.5


def check_points(rows):
    """The estimate (the check error less what the stated accuracy explains) where the rows
    hold it, from the latest run that did; else the check RMSE."""
    estimated = [r for r in rows if "estimate_ratio" in r]
    if estimated:
        rows = [r for r in estimated if r["commit"] == estimated[-1]["commit"]]
    if not rows:
        return None
    key = "estimate_ratio" if estimated else "ratio"
    noisy = [r for r in rows if r["noise_mm"] > 0]
    exact = ", ".join(f"{r[key]:.2f}x" for r in rows if r["noise_mm"] == 0)
    text = ("the estimate (`control.estimated_error_m`): " if estimated else "") + (
        f"{exact} with exact coordinates" if exact else "")
    if noisy:
        ratios, noise = [r[key] for r in noisy], [r["noise_mm"] for r in noisy]
        inside = sum(map(_within_half_again, ratios))
        text += (f"; within 1.5x in {inside} of {len(noisy)} draws with {min(noise):g}-"
                 f"{max(noise):g} mm of survey noise ({min(ratios):.2f}-{max(ratios):.2f}x)")
        if estimated:
            raw = [r["ratio"] for r in noisy]
            text += f"; the check RMSE {min(raw):.1f}-{max(raw):.1f}x"
    return Figure(text.lstrip("; "), all(_within_half_again(r[key]) for r in rows), rows)


def race_at_size(rows):
    latest = {r["dataset"]: r for r in rows
              if r["images"] == 70 and r["schedule"] == "race" and r["max_size"] == 1024}
    if not latest:
        return None
    kind = {"plot": "simulated, 1500x1500", "crops": "crops, 1500x1500",
            "dive": "real, 1280x720"}
    text = "; ".join(f"{d} ({kind.get(d.rstrip('0123456789'), '')}) {r['wall_s']:.0f} s"
                     for d, r in sorted(latest.items()))
    at_size = [r["wall_s"] for d, r in latest.items() if not d.startswith("dive")]
    return Figure(text + "; the replays not measured by it",
                  False if not at_size or max(at_size) > 60 else None, list(latest.values()))


def ties(rows):
    latest = {(r["dataset"], r["tolerance"]): r for r in rows if "tie_margin" in r}
    if not latest:
        return None
    tied = [r for r in latest.values() if r["tie"]]
    if not tied:
        return Figure(f"no tie on {len(latest)} set(s)", None, list(latest.values()))
    worst = {rule: max(r[f"{rule}_gap"] for r in tied) for rule in ("tracks", "fixed")}
    tolerances = "/".join(sorted({f"{r['tolerance']:g}" for r in tied}))
    text = (f"{len(tied)} of {len(latest)} set(s) tied (tolerance {tolerances}): the tracks' "
            f"pick at most {worst['tracks']:.1f}% under the best, the fixed order's "
            f"{worst['fixed']:.1f}%")
    return Figure(text, worst["tracks"] <= 2.0, tied)


def soak(rows):
    r = rows[-1] if rows else None
    return r and Figure(f"{r['cases']:,} cases, {r['failing']} failing, in {r['seconds']:.0f} s",
                        r["cases"] >= 1000 and r["failing"] == 0 and not r["pytest_failed"],
                        [r])


def preempt(rows):
    r = rows[-1] if rows else None
    if r is None:
        return None
    same = r["stopped"]["registered"] == r["faultless"]["registered"]
    beyond = r["redone_s"] - r["running_steps_s"]
    text = (f"{r['frames']} frames, {len(r['stops'])} stops (SIGTERM and SIGKILL): "
            f"{r['redone_s']:.0f} s redone of a {r['faultless_s']:.0f} s run, the steps running "
            f"at the stops had run {r['running_steps_s']:.0f} s; "
            f"{r['stopped']['registered']}/{r['frames']} registered, "
            f"{r['stopped']['points']:,} points (faultless {r['faultless']['points']:,})")
    return Figure(text, same and beyond <= RESTART_S * len(r["stops"]), [r])


#: What a rerun may spend beyond the work that was running when it was stopped: starting
#: Python, finding the race, the enhanced images and the features done (3-4 s on the build
#: machine), and the mapping's own run-to-run spread.
RESTART_S = 10.0


TARGETS = (
    Target(39, "1,000 frames, clear water: every frame in one model",
           "benchmarks/reef_plot.py --frames 1000", "reef_plot", reef_whole),
    Target(39, "1,000 frames: median camera-centre error at most 0.1% of the plot's diagonal",
           "benchmarks/reef_plot.py --frames 1000", "reef_plot", reef_accuracy),
    Target(39, "1,000 frames: sparse `run` at most 0.5x plain pycolmap's time",
           "benchmarks/reef_plot.py --frames 1000 --pipelines plain", "reef_plot",
           _against("plain", 0.5, False)),
    Target(39, "1,000 frames: at most 1.0x the `global_mapping` route, no fewer points",
           "benchmarks/reef_plot.py --frames 1000 --pipelines global", "reef_plot",
           _against("global", 1.0, True)),
    Target(39, "1,000 frames: peak memory under 8 GB",
           "benchmarks/reef_plot.py --frames 1000", "reef_plot", reef_memory),
    Target(39, "whole-run growth exponent from 250 to 1,000 frames at most 1.1",
           "benchmarks/reef_plot.py --frames 250 1000", "reef_plot", reef_growth),
    Target(39, "2,000 frames on a 2-worker Dask cluster: one model, at most 0.6x one process",
           "benchmarks/reef_plot.py --frames 2000 (a Dask row)", "reef_plot_dask",
           lambda rows: None),
    Target(39, "murky water where plain loses a fifth of the frames or splits: every frame in "
           "one model", "benchmarks/reef_plot.py --water turbid",
           "reef_plot", reef_murky),
    Target(40, "the no: at most 1.0x plain pycolmap's whole pipeline on clips that link but "
           "hold no model, and on unrelated tiles", "benchmarks/hopeless.py --clip C",
           "hopeless", hopeless),
    Target(40, "`run` at most 1.3x plain on every set of 11 to 110 frames, never fewer "
           "registered images or points", "benchmarks/run_vs_colmap.py", "run_vs_colmap",
           run_small),
    Target(40, "the race at most 60 s on 70 real 1500x1500 frames, the best found in 18 of 20 "
           "replays", "benchmarks/select_colormap.py --datasets plot70 dive70",
           "select_colormap", race_at_size),
    Target(40, "after a tie, the model within 2% of the best tied candidate's points",
           "benchmarks/ties.py", "ties", ties),
    Target(41, "a repeat survey registered within 2 GSD", "benchmarks/change.py", "change",
           change_registration),
    Target(41, "volume change within 10% of the truth", "benchmarks/change.py", "change",
           change_volume),
    Target(41, "no change where none was made (median within 1 GSD on unchanged ground)",
           "benchmarks/change.py", "change", change_unchanged),
    Target(41, "check-point error within 1.5x of the true error",
           "benchmarks/check_points.py", "check_points", check_points),
    Target(42, "preempted and killed at random points of a few hundred frames: the model as "
           "good as a faultless run's, nothing redone but the steps running at the stops",
           "benchmarks/preempt.py --frames 300", "preempt", preempt),
    Target(42, "1,000 generated corruptions (images, videos, config files, workspaces): none "
           "ends in a traceback, a hang or a changed input", "benchmarks/soak.py", "soak", soak),
)


def _when(rows: list[dict]) -> str:
    days = sorted({r["date"] for r in rows})
    text = days[0] if len(days) == 1 else f"{days[0]} to {days[-1]}"
    return text + (" (shared machine)" if any(r.get("contended") for r in rows) else "")


def table() -> str:
    lines = ["| issue | target | today | measured by | when | met |",
             "|---:|---|---|---|---|---|"]
    cache: dict[str, list[dict]] = {}
    for t in TARGETS:
        if t.results not in cache:  # one read (and one git blame) per results file
            cache[t.results] = rows_of(t.results)
        rows = cache[t.results]
        fig = t.figure(rows) if rows else None
        if fig is None:
            lines.append(f"| {t.issue} | {t.target} | not measured | `{t.benchmark}` | - | - |")
            continue
        met = {True: "yes", False: "**no**", None: "in part"}[fig.met]
        lines.append(f"| {t.issue} | {t.target} | {fig.text} | `{t.benchmark}` | "
                     f"{_when(fig.rows)} | {met} |")
    return "\n".join(lines)


def page(text: str) -> str:
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{table()}\n{END}{tail}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    text = PAGE.read_text()
    new = page(text)
    if args.check:
        if new != text:
            print(f"{PAGE} is stale: run python docs/make_performance.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(new)
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
