"""The tournament's logic with hand-made scores whose right answers are known."""

import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core.errors import OptionsError
from cmapsfm.select.selection import tie_order, verdict_against_no_colormap
from cmapsfm.select.tournament import (
    PairSchedule,
    PairScore,
    Tournament,
    agreement,
    run_race,
    run_tournament,
)

NAMES = [f"f{i:02d}.jpg" for i in range(6)]


def fixed(strength: dict[str, int]):
    """Each candidate scores its own strength on every pair (inliers = strength, matches 2x)."""
    calls = []

    def evaluate(pair, remaining):
        calls.append((pair, list(remaining)))
        return {c: PairScore(2 * strength[c], strength[c]) for c in remaining}

    evaluate.calls = calls
    return evaluate


def test_drops_the_worst_each_round_and_ranks_everyone():
    strength = {"a": 5, "b": 9, "c": 1, "d": 7}
    t = run_tournament(NAMES, list(strength), fixed(strength), seed=3)
    assert [r.dropped for r in t.rounds] == [["c"], ["a"], ["d"]]
    assert [s.name for s in t.ranking] == ["b", "d", "a", "c"]
    # Totals accumulate: b played all 3 rounds, c only the first.
    assert [(s.score, s.rounds, s.eliminated_in) for s in t.ranking] == [
        (27, 3, None), (21, 3, 3), (10, 2, 2), (1, 1, 1)]
    assert t.rounds[0].totals == strength


def test_drop_k_keep_n_and_the_order_inside_a_round():
    strength = {c: v for c, v in zip("abcdefg", (3, 8, 1, 6, 2, 7, 5))}
    t = run_tournament(NAMES, list(strength), fixed(strength), drop=2, keep=3)
    assert [sorted(r.dropped) for r in t.rounds] == [["c", "e"], ["a", "g"]]
    names = [s.name for s in t.ranking]
    assert names[:3] == ["b", "f", "d"]          # survivors by total
    assert names[3:] == ["g", "a", "e", "c"]     # last dropped first, the better of a round first
    assert len(t.rounds) == 2


def test_ties_keep_the_candidate_listed_first():
    t = run_tournament(NAMES, ["original", "enhanced", "jet"],
                       fixed({"original": 0, "enhanced": 0, "jet": 0}))
    assert [s.name for s in t.ranking] == ["original", "enhanced", "jet"]


def test_scores_use_the_chosen_count():
    strength = {"a": 5, "b": 9}
    t = run_tournament(NAMES, ["a", "b"], fixed(strength), score="matches")
    assert t.ranking[0].score == 18


def test_same_seed_same_pairs_and_pairs_do_not_repeat_before_all_are_used():
    def pairs(seed, n=5):
        s = PairSchedule(NAMES, np.random.default_rng(seed))
        return [s.next() for _ in range(n)]

    assert pairs(1) == pairs(1) and pairs(1) != pairs(2)
    first = pairs(4, 5)
    assert sorted(first) == [(NAMES[i], NAMES[i + 1]) for i in range(5)]  # each once
    assert all(NAMES.index(b) == NAMES.index(a) + 1 for a, b in pairs(7, 12))


def test_bad_settings_are_clear_errors():
    ev = fixed({"a": 1, "b": 2})
    with pytest.raises(OptionsError, match="nothing to eliminate"):
        run_tournament(NAMES, ["a", "b"], ev, keep=2)
    with pytest.raises(OptionsError, match="listed twice: a"):
        run_tournament(NAMES, ["a", "b", "a"], ev)
    with pytest.raises(ValueError, match="at least 2 images"):
        run_tournament(NAMES[:1], ["a", "b"], ev)


def test_agreement_counts_first_places_and_top_places():
    runs = [run_tournament(NAMES, list("abcde"), fixed(s), seed=i) for i, s in enumerate([
        dict(a=9, b=8, c=1, d=2, e=3), dict(a=9, b=8, c=1, d=2, e=3),
        dict(a=1, b=9, c=2, d=3, e=4)])]
    stats = agreement(runs, top=2)
    assert stats["most_frequent_winner"] == "a" and stats["agreement"] == pytest.approx(0.667)
    by_name = {d["name"]: d for d in stats["candidates"]}
    assert (by_name["a"]["first"], by_name["b"]["first"], by_name["b"]["top2"]) == (2, 1, 3)


def test_robust_scores_rank_a_broken_link_below_uniform_moderate_links():
    """Like the wreck: 'broken' is strong on every link but one (0 inliers there), 'steady' is
    moderate everywhere. The sum prefers 'broken'; log-inliers and weakest prefer 'steady'."""
    names = [f"f{i:02d}.jpg" for i in range(10)]
    hard = (names[6], names[7])
    fillers = [f"filler{k}" for k in range(9)]

    def evaluate(pair, remaining):
        out = {}
        for c in remaining:
            if c == "broken":
                n = 0 if pair == hard else 3400
            elif c == "steady":
                n = 1500
            else:
                n = 10 + fillers.index(c)
            out[c] = PairScore(2 * n, n)
        return out

    def order(score):
        t = run_tournament(names, ["broken", "steady", *fillers], evaluate, seed=0, score=score,
                           keep=2)
        assert len({r.pair for r in t.rounds}) == len(t.rounds) == 9  # every link, once
        assert t.rounds[0].pair != hard  # (a hard first pair would sink 'broken' under any score)
        ranked = [s.name for s in t.ranking]
        return ranked.index("broken") < ranked.index("steady")

    assert order("inliers") and order("matches")  # the sums are fooled
    assert not order("log-inliers") and not order("weakest")


def test_total_of_each_score():
    from cmapsfm.select.tournament import total_of

    values = [0, 100, 3000]
    assert total_of(values, "inliers") == 3100 and isinstance(total_of(values, "inliers"), int)
    assert total_of(values, "log-inliers") == pytest.approx(np.log1p(values).sum(), abs=1e-6)
    low = np.percentile(values, 10, method="lower")  # 0: the minimum for so few
    assert low <= total_of(values, "weakest") < low + 1
    # Same weakest link: the stronger others break the tie.
    assert total_of([20, 500], "weakest") < total_of([20, 900], "weakest")
    # ... but never outweigh a stronger weakest link.
    assert total_of([20, 900], "weakest") < total_of([21, 30], "weakest")
    with pytest.raises(OptionsError):
        run_tournament(NAMES, ["a", "b"], fixed({"a": 1, "b": 2}), score="median")


def test_hard_pairs_alternate_with_random_ones_and_cover_every_pair():
    names = [f"f{i:02d}.jpg" for i in range(9)]  # 8 pairs
    hardest = [5, 2, 7, 0, 1, 3, 4, 6]
    s = PairSchedule(names, np.random.default_rng(4), hardest)
    drawn = [names.index(s.next()[0]) for _ in range(8)]
    assert sorted(drawn) == list(range(8))            # a cycle uses each pair once
    hard_slots = drawn[0::2]
    # Every hard slot holds the hardest pair not yet drawn.
    for k, i in enumerate(hard_slots):
        earlier = set(drawn[:2 * k])
        assert i == next(h for h in hardest if h not in earlier)
    with pytest.raises(ValueError):
        PairSchedule(names, np.random.default_rng(0), [0, 1, 2])


def test_hard_pairs_put_the_broken_link_in_round_one():
    """Drawing the hard pair first sinks 'broken' under any score: the weak link is seen."""
    names = [f"f{i:02d}.jpg" for i in range(10)]
    hard = 6

    def evaluate(pair, remaining):
        n = {"broken": 0 if pair == (names[hard], names[hard + 1]) else 3400, "steady": 1500}
        return {c: PairScore(n[c], n[c]) for c in remaining}

    hardest = [hard] + [i for i in range(9) if i != hard]
    t = run_tournament(names, ["broken", "steady"], evaluate, hardest_first=hardest)
    assert t.rounds[0].pair == (names[hard], names[hard + 1]) and t.winner == "steady"


# -- the racing schedule -------------------------------------------------------------------------
LONG = [f"f{i:02d}.jpg" for i in range(40)]


def table(means: dict[str, float], spread: float, seed: int = 0):
    """A score table: on pair i, candidate c gets inliers ``means[c] * noise_i,c`` (log-normal
    noise of ``spread``), the same value whenever the pair is asked again."""
    rng = np.random.default_rng(seed)
    cells = {(a, b, c): max(0, round(m * float(np.exp(rng.normal(0, spread)))))
             for a, b in zip(LONG, LONG[1:]) for c, m in means.items()}
    calls = []

    def evaluate(pair, remaining):
        calls.append((pair, list(remaining)))
        return {c: PairScore(2 * cells[(*pair, c)], cells[(*pair, c)]) for c in remaining}

    evaluate.calls = calls
    return evaluate


def test_the_race_never_drops_on_fewer_than_min_pairs_even_a_hopeless_candidate():
    means = {"original": 1000.0, "good": 1100.0, "hopeless": 1.0}
    evaluate = table(means, 0.2)
    t = run_race(LONG, list(means), evaluate, min_pairs=6, max_rounds=20)
    dropped = {c: r.index for r in t.rounds for c in r.dropped}
    assert dropped["hopeless"] == 6  # zero inliers from round 1, out only at round 6
    for s in t.ranking:  # nobody was dropped with fewer than 6 pairs played beside the leader
        assert s.eliminated_in is None or s.rounds >= 6
    assert all(len(remaining) == 3 for _, remaining in evaluate.calls[:6])


def test_the_race_keeps_a_close_second_and_drops_the_clearly_worse():
    means = {"original": 950.0, "best": 1000.0, "half": 500.0, "tenth": 100.0}
    t = run_race(LONG, list(means), table(means, 0.3, seed=1), min_pairs=8, max_rounds=24)
    dropped = {c for r in t.rounds for c in r.dropped}
    assert dropped == {"half", "tenth"}  # 5% behind over 24 noisy pairs is no evidence
    assert {s.name for s in t.ranking[:2]} == {"best", "original"}
    assert len(t.rounds) == 24 and t.ranking[0].rounds == 24


def test_the_race_is_a_fair_race_every_survivor_plays_every_pair():
    means = {c: 100.0 * (k + 1) for k, c in enumerate("abcdefgh")}
    evaluate = table(means, 0.25, seed=2)
    t = run_race(LONG, list(means), evaluate, min_pairs=5, max_rounds=30)
    assert t.winner == "h"
    survivors_before = list(means)
    for rnd in t.rounds:
        assert set(rnd.scores) == set(survivors_before)
        survivors_before = [c for c in survivors_before if c not in rnd.dropped]
    assert len(evaluate.calls) == len(t.rounds)


def test_coarse_rounds_are_scored_by_the_coarse_callback_only():
    means = {"a": 300.0, "b": 300.0, "c": 20.0}  # a and b race to the end
    full, coarse = table(means, 0.0), table(means, 0.0)
    t = run_race(LONG, list(means), full, coarse=coarse, coarse_rounds=4, min_pairs=4,
                 max_rounds=10)
    assert len(coarse.calls) == 4 and len(full.calls) == 6 and len(t.rounds) == 10


def test_race_settings_are_checked():
    means = {"a": 1.0, "b": 2.0}
    with pytest.raises(OptionsError, match="min_pairs"):
        run_race(LONG, list(means), table(means, 0.1), min_pairs=1)
    with pytest.raises(OptionsError, match="max_rounds"):
        run_race(LONG, list(means), table(means, 0.1), min_pairs=9, max_rounds=8)


def test_a_short_sequence_is_raced_on_each_pair_once_and_nobody_drops_on_too_few():
    means = {"a": 300.0, "b": 100.0, "c": 1.0}
    evaluate = table(means, 0.0)
    t = run_race(LONG[:6], list(means), evaluate, min_pairs=8, max_rounds=24)
    pairs = [pair for pair, _ in evaluate.calls]
    assert len(pairs) == 5 == len(set(pairs))  # 6 images: 5 pairs, none twice
    assert not any(r.dropped for r in t.rounds)
    assert [s.name for s in t.ranking] == ["a", "b", "c"]


def test_the_race_stops_when_every_survivor_is_within_tolerance_of_the_leader():
    means = {"a": 1000.0, "b": 995.0, "c": 900.0}  # b 0.5% behind a, c 10%
    stopped = run_race(LONG, list(means), table(means, 0.005), min_pairs=8, max_rounds=24,
                       tolerance=0.02)
    assert len(stopped.rounds) == 8  # c out and b within 2% once 8 pairs are in
    assert [s.name for s in stopped.ranking] == ["a", "b", "c"]
    assert stopped.ranking[2].eliminated_in == 8 and stopped.ranking[1].eliminated_in is None
    endless = run_race(LONG, list(means), table(means, 0.005), min_pairs=8, max_rounds=24)
    assert len(endless.rounds) == 24  # tolerance 0: a and b race to the last round
    assert endless.ranking[1].eliminated_in is None
    with pytest.raises(OptionsError, match="tolerance"):
        run_race(LONG, list(means), table(means, 0.0), tolerance=-0.1)


def test_a_tie_is_said_and_goes_to_the_originals_not_to_a_leader_by_a_hair():
    means = {"bone": 1003.0, "enhanced": 1001.0, "original": 1000.0, "jet": 500.0}
    prefer = ["original", "enhanced", "bone", "jet"]
    t = run_race(LONG, list(means), table(means, 0.005), min_pairs=8, max_rounds=24,
                 tolerance=0.02, prefer=prefer)
    assert len(t.rounds) == 8  # jet out, the rest within 2% of bone: no more pairs needed
    assert t.tie == ["original", "enhanced", "bone"] and t.winner == "original"
    assert [s.name for s in t.ranking] == ["original", "enhanced", "bone", "jet"]
    verdict = verdict_against_no_colormap([t], t.winner, "inliers")
    assert verdict.startswith("A tie: original, enhanced, bone") and "+0." not in verdict
    # Without a preference the leader on totals keeps it; the tie is still said.
    plain = run_race(LONG, list(means), table(means, 0.005), min_pairs=8, tolerance=0.02)
    assert plain.tie[0] == plain.winner and set(plain.tie) == {"original", "enhanced", "bone"}
    assert plain.ranking[0].score == max(s.score for s in plain.ranking)


def test_a_race_without_evidence_stops_after_min_pairs_and_says_why():
    means = {"original": 12.0, "enhanced": 9.0, "bone": 6.0}  # open water: chance inliers
    evaluate = table(means, 0.3)
    t = run_race(LONG, list(means), evaluate, min_pairs=8, max_rounds=24, tolerance=0.02)
    assert len(t.rounds) == 8 and len(evaluate.calls) == 8 and t.no_evidence
    assert t.tie == [] and not any(r.dropped for r in t.rounds)
    verdict = verdict_against_no_colormap([t], t.winner, "inliers", 30)
    assert verdict.startswith("No evidence: no candidate verified 30 inliers on any of the 8")
    # One pair over the floor is evidence: the race goes on.
    def one_link(pair, remaining):
        linked = pair == (LONG[3], LONG[4])
        return {c: PairScore(0, 40 if linked and c == "bone" else 10) for c in remaining}

    first = [3] + [i for i in range(len(LONG) - 1) if i != 3]
    strong = run_race(LONG, list(means), one_link, min_pairs=8, max_rounds=24,
                      hardest_first=first)
    assert not strong.no_evidence and len(strong.rounds) > 8


def test_a_race_whose_first_run_links_nowhere_asks_once_whether_a_model_is_possible():
    means = {"original": 12.0, "enhanced": 9.0, "bone": 6.0}  # open water: chance inliers
    asked = []

    def probe(answer):
        return lambda: asked.append(answer) or answer

    no = run_race(LONG, list(means), table(means, 0.3), min_pairs=8, run=3, probe=probe(False))
    assert asked == [False] and len(no.rounds) == 3 and no.no_evidence
    # A model is possible: the race goes on, to --min-pairs rounds without evidence.
    yes = run_race(LONG, list(means), table(means, 0.3), min_pairs=8, run=3, probe=probe(True))
    assert asked == [False, True] and len(yes.rounds) == 8 and yes.no_evidence
    # A first run that links is evidence: the question is never asked.
    linked = {"original": 300.0, "enhanced": 320.0, "bone": 200.0}
    race = run_race(LONG, list(linked), table(linked, 0.3), min_pairs=8, run=3,
                    probe=probe(False))
    assert asked == [False, True] and not race.no_evidence and len(race.rounds) > 3
    # A pair no candidate verifies a single match on: asked at once.
    blank = run_race(LONG, list(means), lambda pair, rest: {c: PairScore(9, 0) for c in rest},
                     min_pairs=8, run=3, probe=probe(False))
    assert asked == [False, True, False] and len(blank.rounds) == 1 and blank.no_evidence


def test_a_race_asks_once_after_its_first_run_whether_the_frames_hold_depth():
    linked = {"original": 300.0, "enhanced": 320.0, "bone": 200.0}  # every pair verifies
    asked = []

    def depth(answer):
        return lambda played: asked.append(list(played)) or answer

    no = run_race(LONG, list(linked), table(linked, 0.3), min_pairs=8, run=3, depth=depth(False))
    assert len(no.rounds) == 3 and no.no_depth and not no.no_evidence
    assert asked == [[r.pair for r in no.rounds]]
    assert Tournament.from_dict(no.to_dict()).no_depth
    yes = run_race(LONG, list(linked), table(linked, 0.3), min_pairs=8, run=3, depth=depth(True))
    assert len(asked) == 2 and len(asked[1]) == 3 and not yes.no_depth and len(yes.rounds) > 3
    # A race that stopped for want of evidence is not asked.
    means = {"original": 12.0, "enhanced": 9.0, "bone": 6.0}
    run_race(LONG, list(means), table(means, 0.3), min_pairs=8, run=3,
             probe=lambda: False, depth=depth(False))
    assert len(asked) == 2


def test_a_race_with_a_clear_winner_is_no_tie():
    means = {"original": 700.0, "bone": 1000.0, "jet": 950.0}
    t = run_race(LONG, list(means), table(means, 0.005), min_pairs=8, max_rounds=24,
                 tolerance=0.02, prefer=["original", "jet", "bone"])
    assert t.winner == "bone" and t.tie == []  # jet 5% behind is not within 2%
    assert verdict_against_no_colormap([t], t.winner, "inliers").startswith("bone wins: +")


def test_a_tie_is_broken_towards_the_fewest_gray_levels_changed():
    first = sorted(SAMPLES.glob("*.jpg"))[0]
    order = tie_order(first, ["jet", "bone", "enhanced", "original", "hsv"])
    assert order[:2] == ["original", "enhanced"] and set(order[2:]) == {"jet", "bone", "hsv"}
    assert order.index("bone") < order.index("jet")  # bone keeps the gray ramp, jet folds it


def test_the_race_stops_at_the_first_round_every_survivor_is_within_tolerance():
    means = {"a": 1000.0, "b": 990.0, "c": 960.0}

    def means_behind(rnd_index, t):  # each survivor's mean log-ratio to the leader then
        rounds = t.rounds[:rnd_index]
        alive = [c for c in rounds[-1].scores if c not in rounds[-1].dropped]
        lead = max(alive, key=lambda c: rounds[-1].totals[c])
        return [np.mean([np.log1p(r.scores[c].inliers) - np.log1p(r.scores[lead].inliers)
                         for r in rounds]) for c in alive if c != lead]

    stops = []
    for seed in range(10):
        t = run_race(LONG, list(means), table(means, 0.1, seed=seed), min_pairs=8,
                     max_rounds=24, tolerance=0.02)
        stops.append(len(t.rounds))
        for k in range(8, len(t.rounds)):  # went on while a survivor's mean was outside
            assert min(means_behind(k, t)) <= -0.02
        if len(t.rounds) < 24 and len(t.rounds[-1].scores) - len(t.rounds[-1].dropped) > 1:
            assert min(means_behind(len(t.rounds), t)) > -0.02 and len(t.tie) >= 2
    assert min(stops) < 24 and max(stops) > 8  # some stop early, not all at the first chance


def test_a_candidate_far_behind_is_dropped_after_the_first_run_of_pairs():
    means = {"original": 1000.0, "good": 1100.0, "folded": 450.0, "close": 1000.0}
    early = run_race(LONG, list(means), table(means, 0.1), min_pairs=8, max_rounds=24,
                     run=3, far_behind=0.3)
    fell = {s.name: s.eliminated_in for s in early.ranking}
    assert fell["folded"] == 3  # half the inliers on 3 pairs of 3: out after the first run
    assert fell["close"] is None or fell["close"] >= 8  # 10% behind waits for min_pairs
    late = run_race(LONG, list(means), table(means, 0.1), min_pairs=8, max_rounds=24, run=3)
    assert {s.name: s.eliminated_in for s in late.ranking}["folded"] == 8


def test_the_coarse_rounds_last_until_min_pairs_of_them_linked():
    means = {"a": 300.0, "b": 280.0, "c": 30.0}
    blank = {LONG[i] for i in range(0, 40, 2)}  # every 2nd pair: no candidate reaches 30

    def coarse(pair, remaining):
        coarse.calls.append(pair)
        weak = pair[0] in blank
        return {c: PairScore(20, 10 if weak else round(means[c])) for c in remaining}

    coarse.calls = []
    full = table(means, 0.0)
    t = run_race(LONG, list(means), full, coarse=coarse, coarse_rounds=6, min_pairs=6,
                 max_rounds=30, run=1)
    linked = [p for p in coarse.calls if p[0] not in blank]
    assert len(linked) == 6 and len(coarse.calls) > 6  # the blank pairs did not count
    assert sum(r.coarse for r in t.rounds) == len(coarse.calls)
    assert [r.coarse for r in t.rounds] == sorted((r.coarse for r in t.rounds), reverse=True)


def test_the_coarse_rounds_drop_at_their_own_confidence():
    means = {"original": 1000.0, "a": 1000.0, "b": 950.0}
    strict, loose = ({s.name: s.eliminated_in for s in run_race(
        LONG, list(means), table(means, 0.1), coarse=table(means, 0.1, seed=1),
        coarse_rounds=8, min_pairs=8, max_rounds=24, full_size_only=["original"],
        coarse_z=z).ranking} for z in (2.5, 1.0))
    assert loose["b"] is not None and loose["b"] <= 8  # 5% behind: out in the coarse rounds
    assert strict["b"] is None or strict["b"] > loose["b"]


def test_the_coarse_rounds_keep_a_candidate_within_their_margin_for_the_full_size_rounds():
    # "best" trails by 4% at the coarse size and leads by 5% at full size, as pink on a real
    # dive (benchmarks/schedules.py); "weak" is 20% behind at both.
    coarse_means = {"original": 1000.0, "best": 960.0, "other": 1000.0, "weak": 800.0}
    full_means = {"original": 1000.0, "best": 1050.0, "other": 1000.0, "weak": 800.0}

    def race(margin: float):
        return run_race(LONG, list(full_means), table(full_means, 0.02),
                        coarse=table(coarse_means, 0.02, seed=1), coarse_rounds=8, min_pairs=8,
                        max_rounds=24, full_size_only=["original"], coarse_z=1.5,
                        coarse_margin=margin)

    strict, kept = race(0.0), race(0.05)
    out = {c: r.coarse for r in strict.rounds for c in r.dropped}
    assert out["best"] is True and strict.winner != "best"  # dropped on 512 px evidence
    assert kept.winner == "best"
    assert {c: r.coarse for r in kept.rounds for c in r.dropped}["weak"] is True


def test_pairs_drawn_in_runs_share_images_and_still_cover_every_pair_once_a_cycle():
    names = [f"f{i:02d}.jpg" for i in range(31)]  # 30 pairs

    def first_draws(run: int, seed: int) -> list[int]:
        s = PairSchedule(names, np.random.default_rng(seed), run=run)
        return [names.index(s.next()[0]) for _ in range(30)]

    for seed in range(5):
        assert sorted(first_draws(2, seed)) == list(range(30))  # each pair once a cycle

    def images(run: int, seed: int) -> int:
        return len({i + j for i in first_draws(run, seed)[:8] for j in (0, 1)})

    shared = np.mean([images(2, seed) for seed in range(20)])
    alone = np.mean([images(1, seed) for seed in range(20)])
    assert shared < 0.85 * alone  # 8 pairs in runs of 2 need about 12 images, not about 15
    with pytest.raises(ValueError):
        PairSchedule(names, np.random.default_rng(0), run=0)


def test_a_short_sequence_is_scored_coarse_then_replayed_at_full_size():
    means = {"a": 300.0, "b": 290.0, "c": 30.0}
    names = LONG[:12]  # 11 pairs
    full, coarse = table(means, 0.3), table(means, 0.3, seed=1)
    t = run_race(names, list(means), full, coarse=coarse, coarse_rounds=8, min_pairs=8,
                 max_rounds=24)
    coarse_pairs = [pair for pair, _ in coarse.calls]
    full_pairs = [pair for pair, _ in full.calls]
    assert len(coarse_pairs) == 8 == len(set(coarse_pairs))
    assert len(full_pairs) == 11 == len(set(full_pairs))  # every pair once at full size
    assert len(t.rounds) == 19 and t.winner == "a"
    assert all(remaining == ["a", "b"] for _, remaining in full.calls)  # c out after coarse


def test_the_coarse_rounds_never_drop_a_full_size_only_candidate():
    """At the coarse size 'original' looks 30% worse than it is; at full size it leads."""
    names = LONG[:30]
    full = table({"original": 1000.0, "bone": 950.0, "jet": 300.0}, 0.05)
    coarse = table({"original": 600.0, "bone": 900.0, "jet": 250.0}, 0.05, seed=1)
    fair = run_race(names, ["original", "bone", "jet"], full, coarse=coarse, coarse_rounds=8,
                    min_pairs=8, max_rounds=24, full_size_only=["original"])
    assert fair.winner == "original"
    assert {c for r in fair.rounds[:8] for c in r.dropped} == {"jet"}
    coarse = table({"original": 600.0, "bone": 900.0, "jet": 250.0}, 0.05, seed=1)
    blind = run_race(names, ["original", "bone", "jet"], full, coarse=coarse, coarse_rounds=8,
                     min_pairs=8, max_rounds=24)
    assert "original" in blind.rounds[7].dropped and blind.winner == "bone"


def test_the_eliminated_rank_by_their_ratio_to_the_winner_not_by_when_they_fell():
    """'original' outlives 'mid' only because the coarse rounds may not drop it: it still
    ranks below 'mid', which was closer to the winner on the pairs it played."""
    names = LONG[:30]
    full = table({"original": 500.0, "bone": 1000.0, "mid": 650.0}, 0.05)
    coarse = table({"original": 300.0, "bone": 900.0, "mid": 600.0}, 0.05, seed=1)
    t = run_race(names, ["original", "bone", "mid"], full, coarse=coarse, coarse_rounds=8,
                 min_pairs=8, max_rounds=24, full_size_only=["original"])
    fell = {s.name: s.eliminated_in for s in t.ranking}
    assert fell["mid"] == 8 and fell["original"] == 16  # 8 coarse pairs, then 8 full-size
    assert [s.name for s in t.ranking] == ["bone", "mid", "original"]


def test_the_verdict_compares_the_winner_with_the_originals_at_full_size():
    from cmapsfm.select.selection import verdict_against_no_colormap

    names = LONG[:30]
    full = table({"original": 900.0, "bone": 1000.0, "enhanced": 500.0}, 0.0)
    coarse = table({"original": 500.0, "bone": 1000.0, "enhanced": 400.0}, 0.0)
    t = run_race(names, ["original", "enhanced", "bone"], full, coarse=coarse,
                 coarse_rounds=8, min_pairs=8, max_rounds=24, full_size_only=["original"])
    assert t.winner == "bone" and t.ranking[2].name == "enhanced"
    verdict = verdict_against_no_colormap([t], "bone", "inliers")
    # 1000 against 900 on the full-size pairs, not 1000 against 500 on the coarse ones
    assert "+11.1% verified inlier matches against original over the 8 round(s) both " \
           "played at full size" in verdict
    assert "+150.0% verified inlier matches against enhanced over the 8 round(s) both " \
           "played at the coarse size" in verdict


def test_a_tournament_read_back_from_json_gives_the_same_verdict():
    """rounds.json is what the page reads: the race read back has the same rounds, ranking
    and head-to-head counts (coarse rounds left out where full-size ones were shared)."""
    import json

    from cmapsfm.select.tournament import Tournament

    means = {"a": 300.0, "b": 290.0, "c": 20.0}
    t = run_race(LONG, list(means), table(means, 0.2, seed=4), coarse=table(means, 0.2, seed=5),
                 coarse_rounds=4, min_pairs=4, max_rounds=10)
    back = Tournament.from_dict(json.loads(json.dumps(t.to_dict())))
    assert back == t and back.winner == t.winner
    assert any(r.coarse for r in back.rounds) and any(not r.coarse for r in back.rounds)
    for c in means:
        assert back.head_to_head(c, back.winner) == t.head_to_head(c, t.winner)


def with_blank_first_pair(evaluate, blank: dict[str, int]):
    """``evaluate``, except that the first pair asked scores ``blank`` (inliers; matches 2x):
    a pair of views that do not overlap, where only chance matches verify."""
    def wrapped(pair, remaining):
        if len(evaluate.calls) == 0:
            evaluate.calls.append((pair, list(remaining)))
            return {c: PairScore(2 * blank[c], blank[c]) for c in remaining}
        return evaluate(pair, remaining)

    return wrapped


def test_a_pair_no_candidate_verifies_is_no_evidence_and_a_bridged_one_is():
    """The leader gets 0 inliers on a pair of views that do not overlap, 'chance' 19 and
    'bridge' 80. 'chance' is 15% behind on every real pair and goes as soon as it has 8 of
    them; 'bridge', as far behind on the real pairs, joins a link the leader cannot: kept."""
    means = {"best": 200.0, "bridge": 170.0, "chance": 170.0}
    blank = {"best": 0, "bridge": 80, "chance": 19}
    t = run_race(LONG, list(means), with_blank_first_pair(table(means, 0.03), blank),
                 min_pairs=8, max_rounds=24)
    fell = {s.name: s.eliminated_in for s in t.ranking}
    assert fell["chance"] == 9  # 8 real pairs after the blank one
    assert fell["bridge"] is None or fell["bridge"] > 9
    # Counting the blank pair (floor 0), its 3-nat log-ratio hides 24 pairs of evidence.
    counted = run_race(LONG, list(means), with_blank_first_pair(table(means, 0.03), blank),
                       min_pairs=8, max_rounds=24, floor=0)
    assert "chance" not in {c for r in counted.rounds for c in r.dropped}
    with pytest.raises(OptionsError, match="floor"):
        run_race(LONG, list(means), table(means, 0.0), floor=-1)
