"""Clustered mapping: the view graph cut where it is weakest into overlapping clusters, the
clusters mapped as tasks on a real Dask cluster, joined into one model with the true cameras."""

import pytest

from cmapsfm.core.executor import DaskExecutor, LocalExecutor
from cmapsfm.core.options import ReconstructOptions
from cmapsfm.core.workspace import ModelPaths
from cmapsfm.model.groundtruth import accuracy, model_poses
from cmapsfm.sfm.clusters import bisect, partition
from cmapsfm.sfm.mapping import run_mapper
from cmapsfm.testing import synthetic_sequence


def _chain(n: int, weight: int = 100) -> tuple[list[str], dict]:
    names = [f"f{k:03d}" for k in range(n)]
    links = {(names[k], names[k + 1]): weight for k in range(n - 1)}
    links.update({(names[k], names[k + 2]): weight // 2 for k in range(n - 2)})
    return names, links


def test_bisection_cuts_the_weakest_link_between_two_groups():
    names = [f"a{k}" for k in range(6)] + [f"b{k}" for k in range(6)]
    links = {(x, y): 200 for group in ("a", "b") for x in names for y in names
             if x < y and x[0] == y[0] == group}
    links[("a5", "b0")] = 15  # the one weak link between them
    first, second = bisect(names, links)
    assert {frozenset(first), frozenset(second)} == {frozenset(names[:6]),
                                                     frozenset(names[6:])}


def test_a_chain_is_cut_into_runs_of_consecutive_frames_with_overlap():
    names, links = _chain(100)
    clusters = partition(names, links, size=30, overlap=4)
    assert len(clusters) == 4  # 100 -> 50 + 50 -> four of 25
    position = {n: k for k, n in enumerate(names)}
    for cluster in clusters:
        ks = [position[n] for n in cluster]
        assert ks == list(range(ks[0], ks[0] + len(ks)))  # one run, the overlap at its ends
        assert len(cluster) <= 25 + 4
    assert set().union(*clusters) == set(names)
    for left, right in zip(clusters, clusters[1:]):
        assert len(set(left) & set(right)) >= 4  # neighbours share images to align through


def test_pieces_that_share_nothing_are_cut_apart_first():
    a, links_a = _chain(10)
    b = [f"g{k:03d}" for k in range(8)]
    links = {**links_a, **{(b[k], b[k + 1]): 80 for k in range(7)}}
    first, second = bisect(a + b, links)
    assert (set(first), set(second)) == (set(a), set(b))
    with pytest.raises(ValueError):
        partition(a, links_a, size=1, overlap=0)


def _clustered(tmp_path, views: int, executor, size: int):
    truth = synthetic_sequence(tmp_path / "database.db", views, noise_px=0.5, seed=1)
    (tmp_path / "images").mkdir()
    paths = ModelPaths(tmp_path, (tmp_path / "images",))
    opts = ReconstructOptions(mapper="clustered", cluster_size=size, cluster_overlap=15)
    models = run_mapper(paths, tmp_path / "images", opts, 2, views, executor=executor)
    return models, truth, paths


def test_clusters_map_on_a_dask_cluster_into_one_model_with_the_true_cameras(tmp_path):
    with DaskExecutor("", jobs=2, timeout=60) as executor:
        models, truth, paths = _clustered(tmp_path, 240, executor, size=70)
    assert len(list((paths.root / "clusters").iterdir())) == 4  # 240 -> 4 clusters of 60
    assert [m.num_reg_images() for m in models] == [240]
    error = accuracy(models[0], model_poses(truth))
    assert error["evaluated_images"] == 240
    assert error["centre_error_max_fraction"] < 0.01, error


def test_one_cluster_is_the_incremental_mapper_itself(tmp_path):
    with LocalExecutor(1) as executor:
        models, truth, paths = _clustered(tmp_path, 30, executor, size=40)
    assert not (paths.root / "clusters").exists()
    assert [m.num_reg_images() for m in models] == [30]


def test_auto_maps_clustered_only_past_five_clusters_of_images():
    from cmapsfm.sfm.mapping import mapper_for

    opts = ReconstructOptions(cluster_size=200)
    assert opts.mapper == "auto"
    assert mapper_for(opts, 1000) == "incremental" and mapper_for(opts, 1001) == "clustered"
    assert mapper_for(ReconstructOptions(mapper="global"), 5000) == "global"
