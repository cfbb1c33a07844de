"""``select-colormap``: run the elimination tournament on real images and record its verdict.

Every image a round touches is decoded, downscaled (long side ``max_size``) and enhanced once;
a colormap is applied as its 256-entry tone curve on the enhanced gray image, which is exactly
the gray image COLMAP's extractor would see in the colormapped file (see
:func:`cmapsfm.image.colormaps.tone_curve`). Scoring is :class:`~cmapsfm.select.scorer.PairScorer`:
features of an image seen in an earlier round, and scores of a pair already played, are reused,
the candidates of a round run in parallel processes, and an interrupted selection resumes.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core import atomic, progress
from ..core.errors import InputError, OptionsError
from ..core.executor import Executor, using
from ..core.options import EnhanceOptions, FeatureOptions, SelectOptions, to_dict
from ..core.workspace import Workspace
from ..image.batch import readable_images, scan_inputs
from ..image.colormaps import COLORMAPS, check_name
from ..image.imageio import read_image, sequence_order
from ..image.sift import resize_long_side
from ..image.variants import NO_COLORMAP, variant_gray
from .depth import Depth, DepthQuestion
from .evidence import Evidence, Question
from .plot import draw_tournament
from .scorer import PairScorer, Timing
from .settle import Settlement, crown, settle
from .tournament import Round, Tournament, agreement, run_race, run_tournament

log = logging.getLogger(__name__)


def parse_candidates(spec: str) -> list[str]:
    """``"all"`` or a comma-separated list of colormap names, ``original`` and ``enhanced``."""
    if spec.strip() == "all":
        return [*NO_COLORMAP, *COLORMAPS]
    names = [s.strip() for s in spec.split(",") if s.strip()]
    for name in names:
        if name not in NO_COLORMAP:
            check_name(name)
    if len(names) < 2:
        raise OptionsError(f"need at least 2 candidates to compare, got {spec!r}")
    return names


@dataclass
class SelectionResult:
    """What ``select-colormap`` decided and where it wrote it (``ranking_path``)."""

    ranking_path: Path
    winner: str
    ranking: list[dict]
    tournaments: list[Tournament]
    verdict: str
    seconds: float
    timing: Timing = field(default_factory=Timing)
    #: Images left out with ``on_error="skip"``, each with its one-line error.
    failures: dict[str, str] = field(default_factory=dict)
    #: What the earlier run that scored every pair took, when this one only reused it.
    reused_seconds: float | None = None
    #: Whether any model is possible, when a race asked (see ``model_size``).
    evidence: Evidence | None = None
    #: How the race's tie was settled by the tracks (``None``: no tie, or the fixed order).
    settlement: Settlement | None = None
    #: What frames spread along the set showed, when the race's first pairs all turned.
    depth: Depth | None = None

    def cost(self) -> str:
        """``23 rounds in 61.0 s``, or ``reused: 23 rounds from an earlier run, 61 s``."""
        rounds = sum(len(t.rounds) for t in self.tournaments)
        if self.reused_seconds is not None:
            return f"reused: {rounds} rounds from an earlier run, {self.reused_seconds:.0f} s"
        return f"{rounds} round{'s' * (rounds != 1)} in {self.seconds:.1f} s"

    def summary(self) -> dict:
        """The ``--json`` object."""
        out = {"winner": self.winner, "verdict": self.verdict, "ranking": self.ranking,
               "rounds": sum(len(t.rounds) for t in self.tournaments),
               "seconds": round(self.seconds, 3)}
        if len(self.tournaments) > 1:
            out["agreement"] = agreement(self.tournaments)["agreement"]
        return out


# -- the stage -------------------------------------------------------------------------------------
@progress.logged("select-colormap")
def select_colormap(ws: Workspace, opts: SelectOptions | None = None, *,
                    enhance_opts: EnhanceOptions | None = None,
                    feature_opts: FeatureOptions | None = None, on_error: str = "fail",
                    model_size: int | None = None,
                    executor: Executor | None = None) -> SelectionResult:
    """Run ``opts.repeats`` tournaments on ``ws.source``; write ``ws.selection_dir``:
    ``rounds.txt`` (appended round by round), ``rounds.json``, ``ranking.json`` and
    ``tournament.png``.

    Parameters
    ----------
    ws : Workspace
    opts : SelectOptions, optional
        Candidates, schedule (``race`` or the paper's), sizes and the race's rules.
    enhance_opts, feature_opts
        How the enhanced images and the SIFT features are made.
    on_error : {"fail", "skip"}
        An image that does not decode stops the selection, or is left out (listed in
        ``result.failures``).
    model_size : int, optional
        Images a usable model needs. With it, a race whose first run of pairs links under no
        candidate asks whether any model is possible (:func:`.evidence.weigh`), and stops
        with ``result.evidence`` (and ``ranking.json``'s ``evidence``) saying no when none is;
        and one whose first run of pairs all turn asks whether the frames hold depth
        (:class:`.depth.DepthQuestion`), and stops with ``result.depth`` (``depth``) when not.
    executor : Executor, optional
        Candidate evaluations run on it; a local pool of one worker per core by default.

    Returns
    -------
    SelectionResult
        The winner, the ranking, the tournaments and the verdict (a tie says so).

    Raises
    ------
    InputError
        Fewer than 2 images, an unreadable image in a chosen pair, or a bad order file.
    OptionsError
        Unknown candidates, or ``keep`` not below the number of candidates.
    """
    opts = opts or SelectOptions()
    enhance_opts = enhance_opts or EnhanceOptions()
    start = time.perf_counter()
    candidates = parse_candidates(opts.candidates)
    if opts.keep >= len(candidates):
        raise OptionsError(f"keep ({opts.keep}) must be less than the number of candidates "
                           f"({len(candidates)})")
    with using(executor) as pool:
        return _select(ws, opts, enhance_opts, feature_opts or FeatureOptions(), candidates,
                       on_error, model_size, pool, start)


def _select(ws: Workspace, opts: SelectOptions, enhance_opts: EnhanceOptions,
            density: FeatureOptions, candidates: list[str], on_error: str,
            model_size: int | None, executor: Executor, start: float) -> SelectionResult:
    readable, failures = readable_images(ws, on_error=on_error, executor=executor)
    if len(readable) < 2:
        raise InputError(f"need at least 2 images to compare colormaps, found {len(readable)}",
                         ws.source)
    good = set(readable)
    names = [n for n in sequence_order(scan_inputs(ws).names, opts.order) if n in good]
    ws.save_options("enhance", enhance_opts)
    ws.save_options("select", opts)
    ws.clear_partial(ws.selection_dir)
    rounds_txt = ws.selection_file("rounds.txt")
    written = [_header(opts, candidates, names)]  # the whole file is rewritten each round
    atomic.write_text(rounds_txt, written[0])
    rounds_total = opts.repeats * (opts.max_rounds if opts.schedule == "race" else
                                   _round_count(len(candidates), opts.drop, opts.keep))
    tournaments: list[Tournament] = []
    ws.save_options("features", density)
    coarse = _coarse_scorer(ws, opts, enhance_opts, executor, density, len(names))
    with PairScorer(ws, opts, enhance_opts, executor, density) as scorer:
        hardest = _hardest_pairs(ws, scorer, names) if opts.pairs == "hard" else None
        prefer = tie_order(ws.input_path(names[0]), candidates, enhance_opts)
        question = Question(coarse or scorer, names, candidates, model_size or 0)
        depth = DepthQuestion(coarse or scorer, names, candidates)
        with progress.bar("select-colormap", rounds_total) as advance:
            for r in range(opts.repeats):
                if question.no or depth.no:
                    break
                seed = opts.seed + r

                def record(rnd: Round, seed: int = seed) -> None:
                    written.append(_round_text(rnd, seed, opts))
                    atomic.write_text(rounds_txt, "".join(written))
                    advance(1)

                if opts.schedule == "race":
                    tournaments.append(run_race(
                        names, candidates, scorer.evaluate, seed=seed, keep=opts.keep,
                        score=opts.score, min_pairs=opts.min_pairs, max_rounds=opts.max_rounds,
                        z=opts.confidence, tolerance=opts.tolerance,
                        coarse=coarse.evaluate if coarse else None,
                        coarse_rounds=opts.coarse_rounds, coarse_z=opts.coarse_confidence,
                        coarse_margin=opts.coarse_margin,
                        far_behind=opts.far_behind, run=opts.run_length,
                        floor=opts.evidence_floor, full_size_only=["original"],
                        hardest_first=hardest, prefer=prefer, on_round=record,
                        probe=question if model_size else None,
                        depth=depth if model_size else None))
                else:
                    tournaments.append(run_tournament(
                        names, candidates, scorer.evaluate, seed=seed, drop=opts.drop,
                        keep=opts.keep, score=opts.score, hardest_first=hardest,
                        on_round=record))
        settlement = _settled(names, tournaments, opts, scorer) \
            if not (question.no or depth.no) else None
        timing = scorer.timing.plus(coarse.timing) if coarse else scorer.timing

    ranking = _overall_ranking(tournaments)
    winner, seconds = ranking[0]["name"], time.perf_counter() - start
    verdict = verdict_against_no_colormap(tournaments, winner, opts.score, opts.evidence_floor,
                                          question.no, settlement, depth.no)
    written.append(f"\nwinner: {winner}\n{verdict}\n")
    atomic.write_text(rounds_txt, "".join(written))
    record = {"winner": winner, "verdict": verdict, "score": opts.score, "ranking": ranking,
              "images": len(names), "seconds": round(seconds, 3), "timing": timing.to_dict(),
              "options": to_dict(opts), "enhance": to_dict(enhance_opts),
              "no_evidence": all(t.no_evidence for t in tournaments)}
    if question.answer is not None:
        record["evidence"] = question.answer.to_dict()
    if depth.answer is not None:
        record["depth"] = depth.answer.to_dict()
    if settlement:
        record["tie_settled"] = settlement.to_dict()
    reused = _write_records(ws, tournaments, record)
    return SelectionResult(ranking_path=ws.selection_file("ranking.json"), winner=winner,
                           ranking=ranking, tournaments=tournaments, verdict=verdict,
                           seconds=seconds, timing=timing, failures=failures,
                           reused_seconds=reused, evidence=question.answer,
                           settlement=settlement, depth=depth.answer)


def _coarse_scorer(ws: Workspace, opts: SelectOptions, enhance_opts: EnhanceOptions,
                   executor: Executor, density: FeatureOptions, images: int
                   ) -> PairScorer | None:
    """The scorer of the race's coarse rounds, only where they can drop someone (--min-pairs
    pairs); the full-size rounds may replay their pairs, so a short sequence is still ranked
    at full size."""
    size = min(opts.coarse_size or opts.max_size, opts.max_size)
    if opts.schedule != "race" or size >= opts.max_size or images - 1 < opts.min_pairs:
        return None
    return PairScorer(ws, replace(opts, max_size=size), enhance_opts, executor,
                      coarse_density(density, size / opts.max_size))


def _settled(names: list[str], tournaments: list[Tournament], opts: SelectOptions,
             scorer: PairScorer) -> Settlement | None:
    """A single race's tie settled by the tracks (its winner crowned), or ``None``."""
    if not opts.tie_tracks or len(tournaments) != 1:
        return None
    settlement = settle(names, tournaments[0], opts.tie_margin, scorer.tracks)
    if settlement:
        crown(tournaments[0], settlement.winner)
    return settlement


def _write_records(ws: Workspace, tournaments: list[Tournament], record: dict) -> float | None:
    """``rounds.json``, ``tournament.png`` and ``ranking.json`` (``record``, with the earlier
    run's cost when every pair came from its ledger: returned then, else ``None``)."""
    atomic.write_text(ws.selection_file("rounds.json"),
                      json.dumps([t.to_dict() for t in tournaments], indent=1) + "\n")
    if len(tournaments) > 1:
        record["repeats"] = agreement(tournaments)
    earlier = read_selection(ws)
    timing = record["timing"]
    reused = timing["pairs_scored"] == 0 and timing["extractions"] == 0 and \
        earlier.get("options") == record["options"] and "seconds" in earlier
    if reused:  # every pair came from the ledger: keep what the work really cost
        record["seconds"], record["timing"] = earlier["seconds"], earlier["timing"]
    draw_tournament(tournaments, record["ranking"], ws.selection_file("tournament.png"))
    atomic.write_text(ws.selection_file("ranking.json"), json.dumps(record, indent=1) + "\n")
    return earlier["seconds"] if reused else None


def _hardest_pairs(ws: Workspace, scorer: PairScorer, names: list[str]) -> list[int]:
    """Consecutive pair indices, fewest original-image inliers first (ties: in order); the
    counts go to ``selection/difficulty.json``. Scored like any round (the ledger keeps them),
    so the tournament reuses them when ``original`` is a candidate."""
    pairs = list(zip(names, names[1:]))
    with progress.bar("pair difficulty", len(pairs)) as advance:
        scores = scorer.evaluate_many([(pair, ["original"]) for pair in pairs])
        inliers = [s["original"].inliers for s in scores]
        advance(len(pairs))
    order = sorted(range(len(pairs)), key=lambda i: (inliers[i], i))
    atomic.write_text(ws.selection_file("difficulty.json"), json.dumps(
        [{"pair": list(pairs[i]), "original_inliers": inliers[i]} for i in order],
        indent=1) + "\n")
    return order


def coarse_density(density: FeatureOptions, scale: float) -> FeatureOptions:
    """``density`` for images scaled by ``scale`` (< 1): the same keypoints per pixel area.

    A 512 px image holds a quarter of a 1024 px one's keypoints; asking it for as many would
    lower its threshold to the floor (five detections instead of one, measured) for keypoints
    the full-size rounds never see."""
    return replace(density, min_features=round(density.min_features * scale * scale))


def read_selection(ws: Workspace) -> dict:
    """The record ``select-colormap`` last wrote (``ranking.json``), or ``{}``."""
    return atomic.read_json(ws.selection_file("ranking.json"))


def read_tournaments(ws: Workspace) -> list[Tournament]:
    """The tournaments the last ``select-colormap`` in ``ws`` played (``rounds.json``), or
    ``[]``."""
    path = ws.selection_file("rounds.json")
    if not path.exists():
        return []
    try:
        return [Tournament.from_dict(t) for t in json.loads(path.read_text(encoding="utf-8"))]
    except (ValueError, KeyError, TypeError) as err:
        raise atomic.damaged(path, f"not a list of tournaments ({err})") from None


def read_ranking(ws: Workspace) -> list[dict] | None:
    """The ranking recorded by the last ``select-colormap`` in ``ws`` (best first), or ``None``."""
    record = read_selection(ws)
    if not record:
        return None
    if not isinstance(record.get("ranking"), list) or not record["ranking"]:
        raise atomic.damaged(ws.selection_file("ranking.json"), "no ranking in it")
    return record["ranking"]


def read_winner(ws: Workspace) -> str | None:
    """The winner recorded by the last ``select-colormap`` in ``ws``, or ``None``."""
    ranking = read_ranking(ws)
    return ranking[0]["name"] if ranking else None


def _round_count(n: int, drop: int, keep: int) -> int:
    rounds = 0
    while n > keep:
        n -= min(drop, n - keep)
        rounds += 1
    return rounds


def _overall_ranking(tournaments: list[Tournament]) -> list[dict]:
    """One tournament: its ranking with totals. Several: by first places, top-4, mean place."""
    if len(tournaments) == 1:
        return [{"name": s.name, "score": s.score} for s in tournaments[0].ranking]
    stats = agreement(tournaments)["candidates"]
    places: dict[str, list[int]] = {}
    for t in tournaments:
        for place, s in enumerate(t.ranking, 1):
            places.setdefault(s.name, []).append(place)
    rows = [{"name": d["name"], "score": d["first"], "top4": d["top4"],
             "mean_place": round(float(np.mean(places[d["name"]])), 2)} for d in stats]
    rows.sort(key=lambda d: (-d["score"], -d["top4"], d["mean_place"]))
    return rows


def tie_order(image: Path, candidates: list[str],
              enhance_opts: EnhanceOptions | None = None) -> list[str]:
    """How a tie is broken: the originals, then the enhanced images, then the colormaps by
    how far each moves ``image``'s gray levels from the original's (mean absolute change at
    256 px: the fewer pixels changed, the less there is to trust).

    Parameters
    ----------
    image : Path
        The first image of the sequence.
    candidates : list of str
        The raced variants.
    enhance_opts : EnhanceOptions, optional

    Returns
    -------
    list of str
        ``candidates`` in the order a tie goes.
    """
    img = resize_long_side(read_image(image), 256)
    base = variant_gray(img, "original").astype(np.int16)
    change = {c: float(np.abs(variant_gray(img, c, enhance_opts) - base).mean())
              for c in candidates if c not in NO_COLORMAP}
    return [c for c in NO_COLORMAP if c in candidates] + sorted(change, key=change.get)


def verdict_against_no_colormap(tournaments: list[Tournament], winner: str, score: str,
                                floor: int = 30, no_model: Evidence | None = None,
                                settlement: Settlement | None = None,
                                no_depth: Depth | None = None) -> str:
    """One plain sentence: does the winner beat using no colormap, and by how much; for a
    tie, who was tied and how the winner was taken (``settlement``: by the tracks, else by
    the fixed order); for ``no_model`` or ``no_depth``, why none is possible."""
    what = "ratio-test matches" if score == "matches" else "verified inlier matches"
    tie = tournaments[0].tie if len(tournaments) == 1 else []
    if no_model is not None:
        played = len(tournaments[0].rounds)
        return (f"No model is possible: {no_model.sentence()}; and no candidate of "
                f"{len(tournaments[0].candidates)} verifies {floor} on the {played} "
                f"consecutive pair{'s' * (played != 1)} the race played.")
    if no_depth is not None:
        played = len(tournaments[0].rounds)
        return (f"No depth: the race's first {played} consecutive pair"
                f"{'s' * (played != 1)} turned, and {no_depth.sentence()}.")
    if all(t.no_evidence for t in tournaments):
        return (f"No evidence: no candidate verified {floor} inliers on any of the "
                f"{len(tournaments[0].rounds)} pairs played, so the race stopped; {winner} had "
                f"the most {what}. The views may share too little to reconstruct: the match "
                "graph decides.")
    if tie:
        pairs = sum(1 for r in tournaments[0].rounds if not r.coarse)
        kind = {"original": "the originals", "enhanced": "the enhanced images"}
        how = settlement.sentence() if settlement else (
            "a tie goes to the originals, then the enhanced images, then the colormap that "
            "changes the fewest gray levels")
        return (f"A tie: {', '.join(tie)} gave {what} within the race's tolerance of each "
                f"other over {pairs} pairs; {kind.get(winner, winner)} taken ({how}).")
    if winner in NO_COLORMAP:
        kind = "the original images" if winner == "original" else "the enhanced images"
        return f"No colormap wins: {kind} gave the most {what}; reconstruct from them."
    parts = []
    for base in NO_COLORMAP:
        if base not in tournaments[0].candidates:
            continue
        won = lost = rounds = 0
        for t in tournaments:
            a, b, n = t.head_to_head(winner, base)
            won, lost, rounds = won + a, lost + b, rounds + n
        full = any(not r.coarse and winner in r.scores and base in r.scores
                   for r in tournaments[0].rounds)
        played = "round(s) both played"
        if any(r.coarse for r in tournaments[0].rounds):
            played += " at full size" if full else " at the coarse size"
        robust = ""
        if score in ("log-inliers", "weakest"):
            both = [r for r in tournaments[0].rounds if winner in r.totals and base in r.totals]
            if both:
                a, b = both[-1].totals[winner], both[-1].totals[base]
                robust = (f" (weakest link {int(a)} against {int(b)} inliers on the same pairs)"
                          if score == "weakest" else
                          f" (log-inliers {a:.2f} against {b:.2f} on the same pairs)")
        if rounds and lost:
            parts.append(f"{(won / lost - 1) * 100:+.1f}% {what} against {base} over the "
                         f"{rounds} {played}{robust}")
        elif rounds:
            parts.append(f"{won} {what} against none for {base}{robust}")
    if not parts:
        return f"{winner} wins among colormaps only (no 'original' or 'enhanced' candidate)."
    return f"{winner} wins: " + "; ".join(parts) + "."


def _header(opts: SelectOptions, candidates: list[str], names: list[str]) -> str:
    schedule = (f"race (min pairs {opts.min_pairs}, max rounds {opts.max_rounds}, confidence "
                f"{opts.confidence}, tolerance {opts.tolerance}, coarse size "
                f"{opts.coarse_size} until {opts.coarse_rounds} rounds link, confidence "
                f"{opts.coarse_confidence}, margin {opts.coarse_margin}, far behind "
                f"{opts.far_behind}, runs of {opts.run_length}, evidence floor "
                f"{opts.evidence_floor})"
                if opts.schedule == "race" else f"paper (drop {opts.drop})")
    return (f"cmapsfm select-colormap: {len(names)} images, {len(candidates)} candidates, "
            f"schedule {schedule}, score {opts.score}, pairs {opts.pairs}, keep {opts.keep}, "
            f"seed {opts.seed}, repeats {opts.repeats}, max size {opts.max_size}\n")


def _round_text(rnd: Round, seed: int, opts: SelectOptions) -> str:
    lines = [f"\nseed {seed} round {rnd.index}: {rnd.pair[0]} + {rnd.pair[1]}",
             f"  {'candidate':<18}{'matches':>9}{'inliers':>9}{'total':>10}"]
    for c in sorted(rnd.totals, key=lambda c: -rnd.totals[c]):
        s = rnd.scores[c]
        lines.append(f"  {c:<18}{s.matches:>9}{s.inliers:>9}{_fmt(rnd.totals[c]):>10}")
    best = max(s.get(opts.score) for s in rnd.scores.values())
    if opts.schedule == "race" and best < opts.evidence_floor:
        lines.append(f"  no candidate reaches the evidence floor ({opts.evidence_floor}): "
                     "no evidence between any two")
    lines.append(f"  dropped: {', '.join(rnd.dropped) or '-'}")
    return "\n".join(lines) + "\n"


def _fmt(total: int | float) -> str:
    return str(total) if isinstance(total, int) else f"{total:.2f}"


# -- scoring --------------------------------------------------------------------------------------
