"""``select-colormap``: run the elimination tournament on real images and record its verdict.

Every image a round touches is decoded, downscaled (long side ``max_size``) and enhanced once;
a colormap is applied as its 256-entry tone curve on the enhanced gray image, which is exactly
the gray image COLMAP's extractor would see in the colormapped file (see
:func:`cmapsfm.colormaps.tone_curve`). Features are pycolmap's SIFT, matches follow COLMAP's
matcher and inliers COLMAP's two-view verification: the same tools the reconstruction uses.
Features of an image seen in an earlier round, and scores of a pair already played, are reused;
the candidates of a round run in parallel processes. Scores of finished pairs are kept in the
workspace, so an interrupted selection resumes without redoing them.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from . import atomic, progress
from .colormaps import COLORMAPS, check_name, colmap_gray, tone_curve
from .enhance import enhance_image, pixel_signature
from .errors import InputError, OptionsError
from .executor import Executor, LocalExecutor
from .imageio import read_image, scan_images
from .options import EnhanceOptions, SelectOptions, to_dict
from .sift import Features
from .tournament import PairScore, Round, Tournament, agreement, run_tournament
from .workspace import Workspace

log = logging.getLogger(__name__)

#: Candidates that are not colormaps: the enhanced image as it is, and the untouched original.
NO_COLORMAP = ("original", "enhanced")

#: Memory the feature cache may use before it forgets the least recently used feature sets.
FEATURE_CACHE_BYTES = 1 << 30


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


def natural_key(name: str) -> list:
    """Sort key that orders ``frame_2`` before ``frame_10``."""
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def sequence_order(names: list[str], order_file: str | Path | None) -> list[str]:
    """The images in sequence order: as listed in ``order_file``, else natural name order."""
    if not order_file:
        return sorted(names, key=natural_key)
    path = Path(order_file)
    try:
        listed = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines()]
    except OSError as err:
        raise InputError(f"cannot read order file: {err.strerror}", path) from None
    listed = [n for n in listed if n and not n.startswith("#")]
    known = set(names)
    unknown = [n for n in listed if n not in known]
    if unknown:
        raise InputError(f"order file names {len(unknown)} image(s) not in the input folder, "
                         f"first {unknown[0]!r}", path)
    return list(dict.fromkeys(listed))


@dataclass
class Timing:
    """Seconds spent per step, summed over the workers that ran them."""

    prepare: float = 0.0
    extract: float = 0.0
    match: float = 0.0
    verify: float = 0.0
    extractions: int = 0
    pairs_scored: int = 0
    pairs_reused: int = 0

    def to_dict(self) -> dict:
        return {k: round(v, 3) if isinstance(v, float) else v for k, v in vars(self).items()}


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

    def summary(self) -> dict:
        """The ``--json`` object."""
        out = {"winner": self.winner, "ranking": self.ranking,
               "rounds": sum(len(t.rounds) for t in self.tournaments),
               "seconds": round(self.seconds, 3)}
        if len(self.tournaments) > 1:
            out["agreement"] = agreement(self.tournaments)["agreement"]
        return out


# -- the stage -------------------------------------------------------------------------------------
def select_colormap(ws: Workspace, opts: SelectOptions | None = None,
                    enhance_opts: EnhanceOptions | None = None,
                    executor: Executor | None = None) -> SelectionResult:
    """Run ``opts.repeats`` tournaments on ``ws.source``; write ``ws.selection_dir``.

    Candidate evaluations run on ``executor`` (default: a local pool of ``opts.jobs`` workers).

    Writes ``rounds.txt`` (appended round by round), ``rounds.json``, ``ranking.json`` and
    ``tournament.png``.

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
    scan = scan_images(ws.source)
    for name, why in scan.rejected:
        log.warning("ignored: %s", InputError(why, ws.source / name))
    if len(scan.names) < 2:
        raise InputError(f"need at least 2 images to compare colormaps, found {len(scan.names)}",
                         ws.source)
    names = sequence_order(scan.names, opts.order)
    ws.save_options("enhance", enhance_opts)
    ws.save_options("select", opts)

    rounds_txt = ws.selection_file("rounds.txt")
    atomic.write_text(rounds_txt, _header(opts, candidates, names))
    rounds_total = opts.repeats * _round_count(len(candidates), opts.drop, opts.keep)
    tournaments: list[Tournament] = []
    with PairScorer(ws, opts, enhance_opts, executor) as scorer:
        hardest = _hardest_pairs(ws, scorer, names) if opts.pairs == "hard" else None
        with progress.bar("select-colormap", rounds_total) as advance:
            for r in range(opts.repeats):
                seed = opts.seed + r

                def record(rnd: Round, seed: int = seed) -> None:
                    _append(rounds_txt, _round_text(rnd, seed, opts.score))
                    advance(1)

                tournaments.append(run_tournament(
                    names, candidates, scorer.evaluate, seed=seed, drop=opts.drop,
                    keep=opts.keep, score=opts.score, hardest_first=hardest, on_round=record))
        timing = scorer.timing

    ranking = _overall_ranking(tournaments)
    winner = ranking[0]["name"]
    verdict = _verdict(tournaments, winner, opts.score)
    seconds = time.perf_counter() - start
    _append(rounds_txt, f"\nwinner: {winner}\n{verdict}\n")
    atomic.write_text(ws.selection_file("rounds.json"),
                      json.dumps([t.to_dict() for t in tournaments], indent=1) + "\n")
    record = {"winner": winner, "verdict": verdict, "score": opts.score, "ranking": ranking,
              "images": len(names), "seconds": round(seconds, 3), "timing": timing.to_dict(),
              "options": to_dict(opts), "enhance": to_dict(enhance_opts)}
    if len(tournaments) > 1:
        record["repeats"] = agreement(tournaments)
    ranking_path = ws.selection_file("ranking.json")
    from .tournament_plot import draw_tournament

    draw_tournament(tournaments, ranking, ws.selection_file("tournament.png"))
    atomic.write_text(ranking_path, json.dumps(record, indent=1) + "\n")
    return SelectionResult(ranking_path=ranking_path, winner=winner, ranking=ranking,
                           tournaments=tournaments, verdict=verdict, seconds=seconds,
                           timing=timing)


def _hardest_pairs(ws: Workspace, scorer: "PairScorer", names: list[str]) -> list[int]:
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


def read_ranking(ws: Workspace) -> list[dict] | None:
    """The ranking recorded by the last ``select-colormap`` in ``ws`` (best first), or ``None``."""
    path = ws.selection_file("ranking.json")
    try:
        return json.loads(path.read_text(encoding="utf-8"))["ranking"]
    except (OSError, ValueError, KeyError):
        return None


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


def _verdict(tournaments: list[Tournament], winner: str, score: str) -> str:
    """One plain sentence: does the winner beat using no colormap, and by how much."""
    what = "ratio-test matches" if score == "matches" else "verified inlier matches"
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
                         f"{rounds} round(s) both played{robust}")
        elif rounds:
            parts.append(f"{won} {what} against none for {base}{robust}")
    if not parts:
        return f"{winner} wins among colormaps only (no 'original' or 'enhanced' candidate)."
    return f"{winner} wins: " + "; ".join(parts) + "."


def _header(opts: SelectOptions, candidates: list[str], names: list[str]) -> str:
    return (f"cmapsfm select-colormap: {len(names)} images, {len(candidates)} candidates, "
            f"score {opts.score}, pairs {opts.pairs}, drop {opts.drop}, keep {opts.keep}, "
            f"seed {opts.seed}, "
            f"repeats {opts.repeats}, max size {opts.max_size}\n")


def _round_text(rnd: Round, seed: int, score: str) -> str:
    lines = [f"\nseed {seed} round {rnd.index}: {rnd.pair[0]} + {rnd.pair[1]}",
             f"  {'candidate':<18}{'matches':>9}{'inliers':>9}{'total':>10}"]
    for c in sorted(rnd.totals, key=lambda c: -rnd.totals[c]):
        s = rnd.scores[c]
        lines.append(f"  {c:<18}{s.matches:>9}{s.inliers:>9}{_fmt(rnd.totals[c]):>10}")
    lines.append(f"  dropped: {', '.join(rnd.dropped)}")
    return "\n".join(lines) + "\n"


def _fmt(total: int | float) -> str:
    return str(total) if isinstance(total, int) else f"{total:.2f}"


def _append(path: Path, text: str) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(text)


# -- scoring --------------------------------------------------------------------------------------
class PairScorer:
    """Scores candidates on image pairs through an executor, with caches; a context manager.

    ``evaluate(pair, candidates)`` is the callback :func:`run_tournament` needs. Work goes out
    in two waves: features of every (image, candidate) not yet known, then the pairs' matches
    and inliers. Workers get image paths (and features), never pixels; the features they return
    are kept here (least recently used forgotten past ``FEATURE_CACHE_BYTES``).
    """

    def __init__(self, ws: Workspace, opts: SelectOptions, enhance_opts: EnhanceOptions,
                 executor: Executor | None = None) -> None:
        self.ws = ws
        self.opts = opts
        self.timing = Timing()
        self._features: OrderedDict[tuple[str, str], Features] = OrderedDict()
        self._feature_bytes = 0
        self._sizes: dict[str, tuple[int, int]] = {}
        self._stamps: dict[str, str] = {}
        self._extract = _ExtractTask(ws.source, opts.max_size, opts.max_features,
                                     opts.first_octave, enhance_opts)
        self._signature = (f"select:{opts.max_size},{opts.max_features},{opts.first_octave},"
                           f"{pixel_signature(enhance_opts)}")
        self._ledger = ws.ledger("select")
        self._scores: dict[str, PairScore] = {
            key: PairScore(rec["matches"], rec["inliers"])
            for key, rec in self._ledger.load().items()}
        self._own = executor is None
        self._pool = executor or LocalExecutor(opts.jobs)

    def __enter__(self) -> "PairScorer":
        return self

    def __exit__(self, *exc) -> None:
        if self._own:
            self._pool.close()

    def evaluate(self, pair: tuple[str, str], candidates: list[str]) -> dict[str, PairScore]:
        return self.evaluate_many([(pair, candidates)])[0]

    def evaluate_many(self, requests: list[tuple[tuple[str, str], list[str]]]
                      ) -> list[dict[str, PairScore]]:
        """Scores of each ``(pair, candidates)`` request, all computed in the same waves."""
        out: list[dict[str, PairScore]] = [{} for _ in requests]
        todo: dict[str, tuple[int, str, tuple[str, str]]] = {}
        for i, (pair, candidates) in enumerate(requests):
            for c in candidates:
                key = self._key(pair, c)
                if key in self._scores:
                    out[i][c] = self._scores[key]
                    self.timing.pairs_reused += 1
                else:
                    todo.setdefault(key, (i, c, pair))
        needed = list(dict.fromkeys((n, c) for _, c, pair in todo.values() for n in pair
                                    if (n, c) not in self._features))
        fresh: dict[tuple[str, str], Features] = {}
        for outcome in self._pool.map(self._extract, needed):
            feats, size, (prepare, extract) = outcome.get()
            name_c = needed[outcome.index]
            fresh[name_c] = feats
            self._sizes[name_c[0]] = size
            self.timing.prepare += prepare
            self.timing.extract += extract
            self.timing.extractions += 1

        def features(name: str, c: str) -> Features:
            return fresh[(name, c)] if (name, c) in fresh else self._features[(name, c)]

        keys = list(todo)
        items = [(features(pair[0], c), features(pair[1], c), self._sizes[pair[0]],
                  self._sizes[pair[1]]) for _, c, pair in todo.values()]
        for name_c, feats in fresh.items():
            self._remember(name_c, feats)
        records = []
        for outcome in self._pool.map(_score_pair, items):
            score, (match_s, verify_s) = outcome.get()
            key = keys[outcome.index]
            self.timing.match += match_s
            self.timing.verify += verify_s
            self.timing.pairs_scored += 1
            self._scores[key] = score
            records.append({"key": key, "matches": score.matches, "inliers": score.inliers})
        self._ledger.append(records)
        for key, (i, c, _) in todo.items():
            out[i][c] = self._scores[key]
        for i, (pair, candidates) in enumerate(requests):  # a request repeated within the call
            for c in candidates:
                out[i].setdefault(c, self._scores[self._key(pair, c)])
        return out

    def _key(self, pair: tuple[str, str], candidate: str) -> str:
        a, b = (self._stamp(n) for n in pair)
        return f"{self._signature}|{pair[0]}:{a}|{pair[1]}:{b}|{candidate}"

    def _stamp(self, name: str) -> str:
        """Source file size and mtime: part of the resume key."""
        if name not in self._stamps:
            path = self.ws.source / name
            try:
                st = path.stat()
            except OSError as err:
                raise InputError(f"cannot read: {err.strerror}", path) from None
            self._stamps[name] = f"{st.st_size}-{st.st_mtime_ns}"
        return self._stamps[name]

    def _remember(self, key: tuple[str, str], feats: Features) -> None:
        if key in self._features:
            self._features.move_to_end(key)
            return
        self._features[key] = feats
        self._feature_bytes += feats.keypoints.nbytes + feats.descriptors.nbytes
        while self._feature_bytes > FEATURE_CACHE_BYTES and len(self._features) > 1:
            _, old = self._features.popitem(last=False)
            self._feature_bytes -= old.keypoints.nbytes + old.descriptors.nbytes


class _ExtractTask:
    """Worker side: ``(name, candidate)`` in; ``(Features, (width, height), (prepare s,
    extract s))`` out, at the tournament's size.

    A worker decodes, downscales and enhances an image once for all its candidates: the last
    few prepared images are kept per worker thread.
    """

    def __init__(self, source: Path, max_size: int, max_features: int, first_octave: int,
                 enhance_opts: EnhanceOptions) -> None:
        self.source = source
        self.max_size = max_size
        self.max_features = max_features
        self.first_octave = first_octave
        self.enhance_opts = enhance_opts

    def __call__(self, item: tuple[str, str]):
        from .sift import SiftExtractor

        name, candidate = item
        t0 = time.perf_counter()
        original, enhanced = self._prepared(name)
        if candidate == "original":
            gray = original
        elif candidate == "enhanced":
            gray = enhanced
        else:
            gray = cv2.LUT(enhanced, tone_curve(candidate))
        t1 = time.perf_counter()
        cache = _WORKER.__dict__.setdefault("extractors", {})
        key = (self.max_features, self.first_octave)
        if key not in cache:
            cache[key] = SiftExtractor(self.max_features, self.first_octave)
        feats = cache[key].extract(gray)
        return feats, (gray.shape[1], gray.shape[0]), (t1 - t0, time.perf_counter() - t1)

    def _prepared(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """COLMAP gray of the downscaled original and of its enhanced version."""
        path = self.source / name
        try:
            st = path.stat()
        except OSError as err:
            raise InputError(f"cannot read: {err.strerror}", path) from None
        key = (str(path), st.st_size, st.st_mtime_ns, self.max_size,
               pixel_signature(self.enhance_opts))
        images: OrderedDict = _WORKER.__dict__.setdefault("images", OrderedDict())
        if key not in images:
            small = _downscale(read_image(path, at_least=self.max_size), self.max_size)
            images[key] = (colmap_gray(small), colmap_gray(enhance_image(small,
                                                                          self.enhance_opts)))
            while len(images) > WORKER_IMAGES:
                images.popitem(last=False)
        images.move_to_end(key)
        return images[key]


#: Prepared images a worker keeps: a round needs two, the hard-pair pass a few in sequence.
WORKER_IMAGES = 8
_WORKER = threading.local()


def _downscale(img: np.ndarray, max_size: int) -> np.ndarray:
    """Long side at most ``max_size`` (area interpolation), 16-bit kept; never upscaled."""
    from .sift import resize_long_side

    return resize_long_side(img, max_size)


def _score_pair(item) -> tuple[PairScore, tuple[float, float]]:
    """Worker side: matches and verified inliers of two feature sets; (match s, verify s)."""
    from .sift import match, verified_inliers

    feats_a, feats_b, size_a, size_b = item
    t0 = time.perf_counter()
    matches = match(feats_a, feats_b)
    t1 = time.perf_counter()
    inliers = verified_inliers(feats_a, feats_b, matches, size_a, size_b)
    return PairScore(int(len(matches)), int(inliers)), (t1 - t0, time.perf_counter() - t1)
