"""Whether a model is possible, weighed before any build: real frames that link, the pairs a
large set is weighed on, and the margin a coarse weighing leaves."""

from conftest import SAMPLES

from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, SelectOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import scan_images, sequence_order
from cmapsfm.select.evidence import ALL_PAIRS_MAX, WINDOW, Evidence, scored_pairs, weigh
from cmapsfm.select.scorer import PairScorer


def test_the_sample_frames_link_into_one_part_even_when_weighed_small(tmp_path):
    ws = Workspace.create(tmp_path / "ws", SAMPLES)
    names = sequence_order(scan_images(SAMPLES).names, None)
    opts = SelectOptions(max_size=320)
    with PairScorer(ws, opts, EnhanceOptions(), LocalExecutor(1),
                    FeatureOptions(min_features=500)) as scorer:
        found = weigh(scorer, names, ["original", "enhanced", "bone"], needed=6)
        assert scorer.timing.pairs_scored == 2 * len(names) * (len(names) - 1) // 2
    assert found.possible and found.largest_part == len(names) == 12
    assert found.variants == ("original", "enhanced") and found.every_pair
    assert found.linked_pairs >= len(names) - 1  # at least a chain through all of them
    # Weighed again from the ledger: the same answer, nothing scored anew.
    with PairScorer(ws, opts, EnhanceOptions(), LocalExecutor(1),
                    FeatureOptions(min_features=500)) as scorer:
        assert weigh(scorer, names, ["original", "enhanced"], needed=6) == found
        assert scorer.timing.pairs_scored == 0 and scorer.timing.extractions == 0


def test_a_large_set_is_weighed_on_the_pairs_near_each_other_in_capture_order():
    names = [f"f{i:04d}.jpg" for i in range(ALL_PAIRS_MAX + 50)]
    pairs = scored_pairs(names)
    steps = {names.index(b) - names.index(a) for a, b in pairs}
    assert steps == set(range(1, WINDOW + 1))
    assert len(pairs) == sum(min(WINDOW, len(names) - 1 - i) for i in range(len(names)))
    small = scored_pairs(names[:ALL_PAIRS_MAX])
    assert len(small) == ALL_PAIRS_MAX * (ALL_PAIRS_MAX - 1) // 2


def test_a_close_call_is_left_to_the_build_and_a_clear_no_is_said_in_numbers():
    def found(largest: int) -> Evidence:
        return Evidence(images=16, pairs=120, every_pair=True, linked_pairs=largest - 1,
                        largest_part=largest, needed=8, size=512,
                        variants=("original", "enhanced"))

    assert found(7).possible and found(4).possible  # half a model at the coarse size
    assert not found(3).possible
    assert found(3).sentence() == (
        "no variant links more than 3 of 16 images (a model needs 8; fewer than 4 linked at "
        "512 px is a no): 2 of the 120 pairs verify 15 matches under original or enhanced")
