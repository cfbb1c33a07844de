"""The elimination tournament of method.md §3 (the paper's Algorithm 1), apart from any pixels.

Each round takes a random image and its successor in sequence order, scores every remaining
candidate on that pair, adds the scores to running totals and drops the ``drop`` worst totals,
until ``keep`` remain. Scoring is a callback, so the same logic serves the real stage and tests.

A candidate's total over the pairs it played is, by ``score``:

- ``inliers`` / ``matches``: the sum of verified inliers / ratio-test matches (the paper sums
  matches). Sums are dominated by easy pairs.
- ``log-inliers``: the sum of ``log(1 + inliers)``: a link that halves costs the same wherever
  it is, so losing a hard link (143 -> 40) weighs more than gaining on an easy one (3000 -> 3400).
- ``weakest``: the 10th percentile (the lower value: the minimum for up to 10 pairs) of the
  inliers over the pairs played, ties broken by ``log-inliers``: a reconstruction breaks at
  its weakest link.

All remaining candidates are scored on every pair, so their totals always cover the same pairs.

:func:`run_race` is the racing schedule: no candidate is dropped on a handful of pairs. All
survivors are scored on the same growing set of pairs; one is dropped only when, over at least
``min_pairs`` pairs, its per-pair log-ratio to the leader is below zero with confidence (its
mean plus ``z`` standard errors is still negative), or, from the first ``run`` of pairs on,
when it trails by more than ``far_behind`` with that confidence (a colormap that folds the gray
ramp loses half its inliers on every pair). The race stops at a tie: when, over at least
``min_pairs`` pairs, every survivor's mean is within ``tolerance`` of the leader's; bounding
a gap of 2% with confidence would take hundreds of pairs at the few tens of percent real pairs
vary by, so more rounds would only order candidates that are equally good by noise. A pair on
which neither of two candidates verifies ``floor`` inliers (COLMAP's mapper needs 30 to register
an image) is no evidence between them: their counts there are the few chance matches of views
that do not overlap, whose log-ratios (0 against 19 inliers is 3 nats) would swamp the real
differences of a few percent. Early rounds may be scored at a lower resolution (``coarse``),
where a per-pair ratio between candidates is still a fair comparison, until ``coarse_rounds``
of them were evidence (a pair below the floor for everyone tells nothing), with drops at a
lower confidence (``coarse_z``: they only filter, and the full-size rounds may then replay
those pairs) but only beyond ``coarse_margin`` (the best at full size may trail by a few
percent at the coarse size). Pairs come in runs of consecutive pairs (``run``), which share
images and so features.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..core.errors import OptionsError


@dataclass(frozen=True)
class PairScore:
    """One candidate on one pair: ratio-test matches and the inliers among them."""

    matches: int
    inliers: int

    def get(self, score: str) -> int:
        """The count ``score`` is built from (ratio-test matches, or inliers)."""
        return self.matches if score == "matches" else self.inliers


#: The tournament's scores (see the module docstring).
SCORES = ("inliers", "matches", "log-inliers", "weakest")


def total_of(values: Sequence[int], score: str) -> int | float:
    """A candidate's total from its per-pair counts.

    Parameters
    ----------
    values : sequence of int
        ``PairScore.get(score)`` of each pair played.
    score : str
        One of :data:`SCORES`.

    Returns
    -------
    int or float
        An exact integer for the sums, a float rounded to 6 places for the others.
    """
    if score in ("inliers", "matches"):
        return int(sum(values))
    logs = math.fsum(math.log1p(v) for v in values)
    if score == "log-inliers":
        return round(logs, 6)
    if not values:
        return 0.0
    # 10th percentile; the log-sum, scaled below 1, breaks ties without changing the order.
    low = float(np.percentile(np.asarray(values, float), 10, method="lower"))
    return round(low + logs / (1.0 + logs) * 0.999, 6)


@dataclass
class Round:
    """One round: the pair, each remaining candidate's scores, totals after it, who was dropped."""

    index: int
    pair: tuple[str, str]
    scores: dict[str, PairScore]
    totals: dict[str, int | float]
    dropped: list[str]
    coarse: bool = False  # scored at the race's coarse size

    def to_dict(self) -> dict:
        return {"round": self.index, "pair": list(self.pair),
                "scores": {c: asdict(s) for c, s in self.scores.items()},
                "totals": dict(self.totals), "dropped": list(self.dropped),
                "coarse": self.coarse}

    @classmethod
    def from_dict(cls, d: dict) -> "Round":
        return cls(index=d["round"], pair=tuple(d["pair"]),
                   scores={c: PairScore(**s) for c, s in d["scores"].items()},
                   totals=dict(d["totals"]), dropped=list(d["dropped"]),
                   coarse=bool(d.get("coarse", False)))


@dataclass
class Standing:
    """A candidate's final place: its total and how many rounds it played."""

    name: str
    score: int | float
    rounds: int
    eliminated_in: int | None  # round it was dropped in; None for the survivors


@dataclass
class Tournament:
    """A finished tournament: its rounds and the ranking, best first."""

    seed: int
    score: str
    candidates: list[str]
    rounds: list[Round] = field(default_factory=list)
    ranking: list[Standing] = field(default_factory=list)
    #: The race's survivors it could not tell apart, the one taken first; empty: no tie.
    tie: list[str] = field(default_factory=list)
    #: The race stopped because no candidate reached the evidence floor on any pair played.
    no_evidence: bool = False
    #: The race stopped because its ``depth`` probe found the frames hold no baseline.
    no_depth: bool = False

    @property
    def winner(self) -> str:
        return self.ranking[0].name

    def head_to_head(self, a: str, b: str) -> tuple[int, int, int]:
        """Counts of ``a`` and ``b`` (inliers, or matches for ``matches``) summed over the rounds
        both played at full size (all they both played when none was), and how many those
        were."""
        both = [r for r in self.rounds if a in r.scores and b in r.scores]
        both = [r for r in both if not r.coarse] or both
        return (sum(r.scores[a].get(self.score) for r in both),
                sum(r.scores[b].get(self.score) for r in both), len(both))

    def to_dict(self) -> dict:
        return {"seed": self.seed, "score": self.score, "candidates": self.candidates,
                "winner": self.winner,
                "ranking": [asdict(s) for s in self.ranking], "tie": list(self.tie),
                "no_evidence": self.no_evidence, "no_depth": self.no_depth,
                "rounds": [r.to_dict() for r in self.rounds]}

    @classmethod
    def from_dict(cls, d: dict) -> "Tournament":
        """The inverse of :meth:`to_dict` (``rounds.json`` holds a list of these)."""
        return cls(seed=d["seed"], score=d["score"], candidates=list(d["candidates"]),
                   rounds=[Round.from_dict(r) for r in d["rounds"]],
                   ranking=[Standing(**s) for s in d["ranking"]], tie=list(d.get("tie", [])),
                   no_evidence=bool(d.get("no_evidence", False)),
                   no_depth=bool(d.get("no_depth", False)))


class PairSchedule:
    """Random consecutive pairs ``(i, i+1)``: each pair once, in random order, before any repeats.

    With ``hardest_first`` (pair indices, hardest first), draws alternate between the hardest
    pair not yet drawn in this cycle and a random one, so the weak links that break models are
    played early, while easy pairs still are.
    """

    def __init__(self, names: Sequence[str], rng: np.random.Generator,
                 hardest_first: Sequence[int] | None = None, run: int = 1) -> None:
        if len(names) < 2:
            raise ValueError("a tournament needs at least 2 images")
        if run < 1:
            raise ValueError("run must be >= 1")
        self._names = list(names)
        self._rng = rng
        self._run = run
        self._hard = list(hardest_first) if hardest_first is not None else None
        if self._hard is not None and sorted(self._hard) != list(range(len(names) - 1)):
            raise ValueError("hardest_first must list every pair index once")
        self._queue: list[int] = []

    def _cycle(self) -> list[int]:
        shuffled = [int(i) for i in self._rng.permutation(len(self._names) - 1)]
        if self._hard is not None:
            out: list[int] = []
            sources = (iter(self._hard), iter(shuffled))
            while len(out) < len(shuffled):
                for source in sources:
                    i = next((i for i in source if i not in out), None)
                    if i is not None:
                        out.append(i)
            shuffled = out
        return self._in_runs(shuffled)

    def _in_runs(self, order: list[int]) -> list[int]:
        """``order`` with each drawn pair followed by up to ``run - 1`` of its successors
        (those not drawn yet in this cycle)."""
        out: list[int] = []
        taken: set[int] = set()
        for i in order:
            j = i
            while j not in taken and j < len(self._names) - 1 and j - i < self._run:
                out.append(j)
                taken.add(j)
                j += 1
        return out

    def next(self) -> tuple[str, str]:
        if not self._queue:
            self._queue = self._cycle()
        i = self._queue.pop(0)
        return self._names[i], self._names[i + 1]


def _checked(candidates: Sequence[str], keep: int, score: str) -> list[str]:
    """``candidates`` as a list, after the checks every schedule needs."""
    candidates = list(candidates)
    if len(set(candidates)) != len(candidates):
        raise OptionsError("candidates are listed twice: " + ", ".join(
            c for c, n in Counter(candidates).items() if n > 1))
    if keep >= len(candidates):
        raise OptionsError(f"keep ({keep}) must be less than the number of candidates "
                           f"({len(candidates)}): there is nothing to eliminate")
    if score not in SCORES:
        raise OptionsError(f"score must be one of {', '.join(SCORES)}, not {score!r}")
    return candidates


def run_tournament(names: Sequence[str], candidates: Sequence[str],
                   evaluate: Callable[[tuple[str, str], list[str]], dict[str, PairScore]], *,
                   seed: int = 0, drop: int = 1, keep: int = 1, score: str = "inliers",
                   hardest_first: Sequence[int] | None = None,
                   on_round: Callable[[Round], None] | None = None) -> Tournament:
    """The paper's tournament over ``names`` (in sequence order): each round drops the
    ``drop`` worst totals until ``keep`` remain.

    Parameters
    ----------
    names : sequence of str
    candidates : sequence of str
    evaluate : callable
        ``(pair, remaining) -> {candidate: PairScore}``.
    drop, keep : int
        Dropped per round; survivors at the end.
    score : str
        One of :data:`SCORES`.
    hardest_first, on_round
        See :class:`PairSchedule`; ``on_round`` is called with each :class:`Round`.

    Returns
    -------
    Tournament
        Survivors by total, then the eliminated, the last dropped first. Equal totals keep
        the candidate listed earlier (listing ``original`` and ``enhanced`` first makes ties
        favour no colormap).
    """
    candidates = _checked(candidates, keep, score)
    order = {c: i for i, c in enumerate(candidates)}
    schedule = PairSchedule(names, np.random.default_rng(seed), hardest_first)
    result = Tournament(seed=seed, score=score, candidates=candidates)
    totals: dict[str, int | float] = {c: 0 for c in candidates}
    values: dict[str, list[int]] = {c: [] for c in candidates}
    played = {c: 0 for c in candidates}
    eliminated: list[Standing] = []
    remaining = list(candidates)
    while len(remaining) > keep:
        pair = schedule.next()
        scores = evaluate(pair, list(remaining))
        for c in remaining:
            values[c].append(scores[c].get(score))
            totals[c] = total_of(values[c], score)
            played[c] += 1
        worst_first = sorted(remaining, key=lambda c: (totals[c], -order[c]))
        dropped = worst_first[:min(drop, len(remaining) - keep)]
        index = len(result.rounds) + 1
        rnd = Round(index=index, pair=pair, scores={c: scores[c] for c in remaining},
                    totals={c: totals[c] for c in remaining}, dropped=dropped)
        result.rounds.append(rnd)
        # Worst first here; the ranking reverses the list, so later and better rank higher.
        eliminated += [Standing(c, totals[c], played[c], index) for c in dropped]
        remaining = [c for c in remaining if c not in dropped]
        if on_round is not None:
            on_round(rnd)
    survivors = sorted(remaining, key=lambda c: (-totals[c], order[c]))
    result.ranking = [Standing(c, totals[c], played[c], None) for c in survivors]
    result.ranking += list(reversed(eliminated))
    return result


def run_race(names: Sequence[str], candidates: Sequence[str],
             evaluate: Callable[[tuple[str, str], list[str]], dict[str, PairScore]], *,
             seed: int = 0, keep: int = 1, score: str = "inliers", min_pairs: int = 8,
             max_rounds: int = 24, z: float = 2.5, tolerance: float = 0.0,
             coarse: Callable[[tuple[str, str], list[str]], dict[str, PairScore]] | None = None,
             coarse_rounds: int = 0, coarse_z: float | None = None, coarse_margin: float = 0.0,
             far_behind: float = 0.0, full_size_only: Sequence[str] = (), run: int = 1,
             floor: int = 30, hardest_first: Sequence[int] | None = None,
             prefer: Sequence[str] = (), probe: Callable[[], bool] | None = None,
             depth: Callable[[list[tuple[str, str]]], bool] | None = None,
             on_round: Callable[[Round], None] | None = None) -> Tournament:
    """Race ``candidates`` over pairs of ``names`` (see the module docstring).

    Parameters
    ----------
    names, candidates : sequence of str
        The images in sequence order (round ``k`` plays two consecutive ones); the variants
        raced (at least ``keep + 1``). The race ends when ``keep`` remain.
    evaluate, coarse : callable
        ``(pair, remaining) -> {candidate: PairScore}`` at full size, and at the coarse size
        (once a pair) until ``coarse_rounds`` rounds reached ``floor`` for some candidate.
    min_pairs, z : int, float
        A candidate is dropped only when, over at least ``min_pairs`` pairs, its mean per-pair
        log-ratio to the leader plus ``z`` standard errors is below zero; in a coarse round,
        plus ``coarse_z`` (``z`` when not given) below ``-coarse_margin`` (the best at full
        size may trail by a few percent at the coarse size); from ``run`` pairs (and 3) on,
        when that sum is below ``-far_behind`` (0: never).
    max_rounds, score : int, str
        At most this many rounds; what the totals rank by (one of :data:`SCORES`).
    tolerance : float
        A tie: every survivor's mean log-ratio to the leader is within this over at least
        ``min_pairs`` pairs, after a full-size round; the race stops there (0: never). At the
        end, the survivors so close to the leader are a tie too (:attr:`Tournament.tie`).
    full_size_only : sequence of str
        Judged on the full-size rounds alone, never dropped in a coarse one (a lower
        resolution can favour the contrast-stretched variants over the originals).
    floor, prefer : int, sequence of str
        The pairs that count between two candidates: where one has at least ``floor`` (0:
        all); a tie goes to the first of ``prefer`` among the tied (then the leader).
    probe : callable, optional
        ``() -> bool``: is a model possible at all? Asked once, when :meth:`_Race.nothing_links`;
        a no stops the race there, with :attr:`Tournament.no_evidence`.
    depth : callable, optional
        ``(pairs played) -> bool``: may the frames hold depth? Asked once, after the first
        ``run`` of pairs; a no stops the race there, with :attr:`Tournament.no_depth`.
    run, hardest_first, on_round
        See :class:`PairSchedule`; ``on_round`` is called with each :class:`Round`.

    Returns
    -------
    Tournament
        Survivors by full-size totals (a tie's winner first; equal totals: the one listed
        first), then the eliminated by their mean per-pair log-ratio to the winner.
    """
    candidates = _checked(candidates, keep, score)
    _check_race(floor, min_pairs, max_rounds, tolerance)
    schedule = PairSchedule(names, np.random.default_rng(seed), hardest_first, run)
    pairs = len(names) - 1
    race = _Race(candidates, score, keep, min_pairs, z, tolerance, floor, set(full_size_only),
                 coarse_z, coarse_margin, far_behind if far_behind > 0 else None, max(run, 3))
    result = Tournament(seed=seed, score=score, candidates=candidates)
    played: dict[bool, set[tuple[str, str]]] = {True: set(), False: set()}
    coarse_rounds = coarse_rounds if coarse is not None else 0
    while len(race.remaining) > keep and not race.stopped:
        # Coarse until coarse_rounds of them linked, leaving min_pairs rounds for full size.
        is_coarse = race.linked_rounds < coarse_rounds and not played[False] \
            and len(played[True]) < min(pairs, max_rounds - min_pairs)
        if not is_coarse and (len(result.rounds) >= max_rounds or len(played[False]) >= pairs):
            break
        pair = schedule.next()
        while pair in played[is_coarse]:
            pair = schedule.next()
        played[is_coarse].add(pair)
        scores = (coarse if is_coarse else evaluate)(pair, list(race.remaining))
        rnd = race.play(len(result.rounds) + 1, pair, scores, is_coarse)
        result.rounds.append(rnd)
        if on_round is not None:
            on_round(rnd)
        if probe is not None and race.nothing_links(scores, len(result.rounds), run):
            race.no_evidence = not probe()
            probe = None  # asked once
        if depth is not None and not race.stopped and len(result.rounds) >= min(run, pairs):
            race.no_depth = not depth([r.pair for r in result.rounds])
            depth = None  # asked once
    result.ranking, result.tie = race.ranking(prefer)
    result.no_evidence, result.no_depth = race.no_evidence, race.no_depth
    return result


def _check_race(floor: int, min_pairs: int, max_rounds: int, tolerance: float) -> None:
    if floor < 0:
        raise OptionsError(f"floor must be >= 0, not {floor}")
    if min_pairs < 2 or max_rounds < min_pairs:
        raise OptionsError(f"need 2 <= min_pairs ({min_pairs}) <= max_rounds ({max_rounds})")
    if tolerance < 0:
        raise OptionsError(f"tolerance must be >= 0, not {tolerance}")


class _Race:
    """The running state of :func:`run_race`: each candidate's counts, who remains."""

    def __init__(self, candidates: list[str], score: str, keep: int, min_pairs: int, z: float,
                 tolerance: float, floor: int, full_size_only: set[str],
                 coarse_z: float | None, coarse_margin: float, far_behind: float | None,
                 early_pairs: int) -> None:
        self.score, self.keep, self.min_pairs, self.z = score, keep, min_pairs, z
        self.tolerance, self.floor, self.full_size_only = tolerance, floor, full_size_only
        self.coarse_z = z if coarse_z is None else coarse_z
        self.coarse_margin = coarse_margin
        self.far_behind, self.early_pairs = far_behind, early_pairs
        self.coarse_rounds = 0  # played so far
        self.order = {c: i for i, c in enumerate(candidates)}
        self.values: dict[str, list[int]] = {c: [] for c in candidates}
        self.full_values: dict[str, list[int]] = {c: [] for c in candidates}
        self.remaining = list(candidates)
        self.eliminated: list[Standing] = []
        self.close = False
        # Rounds on which some candidate reached the floor: none after ``min_pairs`` rounds
        # and the race has no evidence to drop anybody with; it stops.
        self.linked_rounds = 0
        self.no_evidence = False
        self.no_depth = False

    def nothing_links(self, scores: dict[str, PairScore], played: int, run: int) -> bool:
        """Whether to ask if a model is possible at all: no candidate reached the floor on
        the first run of pairs, or on this round none verified a single match."""
        return self.floor > 0 and self.linked_rounds == 0 and (
            played == min(run, self.min_pairs) or max(s.inliers for s in scores.values()) == 0)

    @property
    def stopped(self) -> bool:
        """Within tolerance of each other, no evidence to drop anybody with, or no depth."""
        return self.close or self.no_evidence or self.no_depth

    def totals(self, members: list[str]) -> dict[str, int | float]:
        """Totals over the full-size rounds once there are any (the coarse ones only filter)."""
        return {c: total_of(self.full_values[c] or self.values[c], self.score) for c in members}

    def leader(self, totals: dict[str, int | float]) -> str:
        return min(self.remaining, key=lambda c: (-totals[c], self.order[c]))

    def evidence(self, c: str, leader: str) -> np.ndarray:
        """``c``'s per-pair log-ratios to ``leader`` on the pairs that count between them."""
        pick = self.full_values if c in self.full_size_only else self.values
        return _log_ratios(pick[c], pick[leader], self.floor)

    def behind(self, ratios: np.ndarray, z: float, margin: float) -> float | None:
        """The mean log-ratio to the leader when it is behind by more than ``margin`` with
        confidence ``z`` over ``min_pairs`` pairs, or by more than ``far_behind`` from
        ``early_pairs`` on."""
        out = _confidently_behind(ratios, self.min_pairs, z, margin)
        if out is None and self.far_behind is not None:
            out = _confidently_behind(ratios, self.early_pairs, z, self.far_behind)
        return out

    def within(self, ratios: np.ndarray) -> bool:
        """Tied with the leader: a mean log-ratio within ``tolerance`` over ``min_pairs``."""
        return len(ratios) >= self.min_pairs and float(ratios.mean()) > -self.tolerance

    def play(self, index: int, pair: tuple[str, str], scores: dict[str, PairScore],
             is_coarse: bool) -> Round:
        """Add one round's scores; drop who is confidently behind the leader."""
        self.coarse_rounds += is_coarse
        for c in self.remaining:
            self.values[c].append(scores[c].get(self.score))
            if not is_coarse:
                self.full_values[c].append(self.values[c][-1])
        # Coarse rounds count too: a set whose pairs are chance matches at the coarse size on
        # min_pairs pairs stops there, and the build's match graph decides the rest.
        self.linked_rounds += max(scores[c].get(self.score) for c in self.remaining) \
            >= self.floor
        self.no_evidence = self.floor > 0 and self.linked_rounds == 0 \
            and len(self.values[self.remaining[0]]) >= self.min_pairs
        totals = self.totals(self.remaining)
        leader = self.leader(totals)
        evidence = {c: self.evidence(c, leader) for c in self.remaining}
        z = self.coarse_z if is_coarse else self.z
        margin = self.coarse_margin if is_coarse else 0.0
        behind = {c: self.behind(evidence[c], z, margin) for c in self.remaining if c != leader}
        dropped = sorted((c for c, out in behind.items() if out is not None),
                         key=lambda c: (behind[c], -self.order[c]))
        dropped = dropped[:len(self.remaining) - self.keep]
        self.close = self.tolerance > 0 and not is_coarse and all(
            self.within(evidence[c]) for c in self.remaining if c != leader and c not in dropped)
        self.eliminated += [Standing(c, totals[c], len(self.values[c]), index) for c in dropped]
        self.remaining = [c for c in self.remaining if c not in dropped]
        return Round(index=index, pair=pair, scores={c: scores[c] for c in totals},
                     totals=totals, dropped=dropped, coarse=is_coarse)

    def tied(self, leader: str) -> list[str]:
        """The survivors within ``tolerance`` of ``leader`` (by their mean log-ratio over at
        least ``min_pairs`` pairs), the leader first; only it when the race ended decided."""
        if self.tolerance <= 0 or len(self.remaining) <= self.keep:
            return [leader]
        return [leader] + [c for c in self.remaining
                           if c != leader and self.within(self.evidence(c, leader))]

    def ranking(self, prefer: Sequence[str]) -> tuple[list[Standing], list[str]]:
        """Survivors by total (a tie's winner by ``prefer`` first), then the eliminated by
        their mean per-pair log-ratio to the winner; and the tie (empty: none)."""
        totals = self.totals(self.remaining)
        tie = self.tied(self.leader(totals))
        rank = {c: i for i, c in enumerate(prefer)}
        tie.sort(key=lambda c: (rank.get(c, len(rank)), -totals[c], self.order[c]))
        rest = sorted((c for c in self.remaining if c not in tie),
                      key=lambda c: (-totals[c], self.order[c]))
        ranking = [Standing(c, totals[c], len(self.values[c]), None) for c in tie + rest]
        winner = tie[0]
        ranking += sorted(reversed(self.eliminated),
                          key=lambda s: -self.against_winner(s.name, winner))
        return ranking, tie if len(tie) > 1 else []

    def against_winner(self, c: str, winner: str) -> float:
        """Mean per-pair log-ratio to the winner over the pairs both played (full-size ones
        for ``full_size_only``): not the order of elimination, which would rank a candidate
        the coarse rounds could not drop above better ones they dropped."""
        own = self.values[c]
        if c in self.full_size_only and self.full_values[c]:
            own = self.full_values[c]
        start = 0 if own is self.values[c] else self.coarse_rounds
        theirs = self.values[winner][start:start + len(own)]
        ratios = _log_ratios(own, theirs, self.floor)
        return float(np.mean(ratios if len(ratios) else _log_ratios(own, theirs, 0)))


def _log_ratios(own: Sequence[int], leader: Sequence[int], floor: int) -> np.ndarray:
    """``log(1 + own) - log(1 + leader)`` per pair both played (the last ``len(own)`` of the
    leader's), on the pairs where one of the two counts reaches ``floor``."""
    a = np.asarray(own, float)
    b = np.asarray(leader[len(leader) - len(own):], float)
    kept = np.maximum(a, b) >= floor
    return np.log1p(a[kept]) - np.log1p(b[kept])


def _confidently_behind(ratios: np.ndarray, min_pairs: int, z: float,
                        margin: float) -> float | None:
    """The mean of the per-pair log-ratios to the leader when it is below ``-margin`` with
    confidence ``z``, else ``None``. Never on fewer than ``min_pairs`` pairs."""
    if len(ratios) < min_pairs:
        return None
    mean, error = _mean_and_error(ratios, z)
    return mean if mean + error < -margin else None


def _mean_and_error(ratios: np.ndarray, z: float) -> tuple[float, float]:
    """The mean of ``ratios`` and ``z`` standard errors of it."""
    spread = max(float(ratios.std(ddof=1)), 0.01)  # a constant gap still has some doubt
    return float(ratios.mean()), z * spread / math.sqrt(len(ratios))


def agreement(tournaments: Sequence[Tournament], top: int = 4) -> dict:
    """How often each candidate finished first and in the top ``top`` over several tournaments.

    ``agreement`` is the share of tournaments won by the most frequent winner (1.0: all agree).
    """
    n = len(tournaments)
    firsts = Counter(t.winner for t in tournaments)
    tops = Counter(s.name for t in tournaments for s in t.ranking[:top])
    names = list(tournaments[0].candidates) if tournaments else []
    per = [{"name": c, "first": firsts.get(c, 0), f"top{top}": tops.get(c, 0)} for c in names]
    per.sort(key=lambda d: (-d["first"], -d[f"top{top}"], names.index(d["name"])))
    modal, wins = firsts.most_common(1)[0] if n else (None, 0)
    return {"tournaments": n, "most_frequent_winner": modal,
            "agreement": round(wins / n, 3) if n else 0.0, "candidates": per}
