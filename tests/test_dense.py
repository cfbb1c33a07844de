"""dense: CPU plane-sweep stereo and pycolmap fusion on a ray-cast scene with known depth."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import digest_tree

from cmapsfm.cli import main
from cmapsfm.core import errors
from cmapsfm.core.options import DenseOptions
from cmapsfm.core.ply import read_vertices, vertex_count
from cmapsfm.core.workspace import Workspace
from cmapsfm.dense.stage import dense
from cmapsfm.dense.stereo import (
    inverse_depth_planes,
    normals_from_depth,
    read_colmap_array,
    write_colmap_array,
)
from cmapsfm.survey.texture import texture
from cmapsfm.testing import cloud_scores, make_scene, surface_samples

FAST = dict(max_image_size=320)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """320 x 240 renders of the scene, its exact sparse model and the true surface."""
    root = tmp_path_factory.mktemp("scene")
    images, model, views = make_scene(root, width=320, height=240, views=6)
    depths = np.concatenate([v.depth[v.depth > 0] for v in views])
    return {"images": images, "model": model, "views": views,
            "truth": surface_samples(views), "tau": 0.02 * float(np.median(depths))}


def workspace_of(scene, root: Path) -> Workspace:
    ws = Workspace.create(root, scene["images"])
    shutil.copytree(scene["model"], ws.sparse_model_dir(0))
    return ws


def points_of(path: Path) -> np.ndarray:
    v = read_vertices(path)
    return np.stack([v["x"], v["y"], v["z"]], axis=1)


def dense_K(K):
    """COLMAP's MVS puts pixel centres at integer coordinates."""
    return K - np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])


def reference_and_sources(scene, gray):
    """View 2 of the scene and four neighbours as source views, their pixels ``gray(view)``."""
    from cmapsfm.dense.stereo import SourceView

    views = scene["views"]
    ref = views[2]
    sources = []
    for j in (1, 3, 0, 4):
        R = views[j].R @ ref.R.T
        sources.append(SourceView(gray(views[j]), dense_K(views[j].K), R,
                                  views[j].t - R @ ref.t))
    return ref, sources


def test_colmap_array_round_trip(tmp_path):
    depth = np.random.default_rng(0).random((7, 5)).astype(np.float32)
    normals = np.random.default_rng(1).random((7, 5, 3)).astype(np.float32)
    write_colmap_array(tmp_path / "d.bin", depth)
    write_colmap_array(tmp_path / "n.bin", normals)
    assert (tmp_path / "d.bin").read_bytes().startswith(b"5&7&1&")
    np.testing.assert_array_equal(read_colmap_array(tmp_path / "d.bin"), depth)
    np.testing.assert_array_equal(read_colmap_array(tmp_path / "n.bin"), normals)
    # Channel by channel, as COLMAP's Mat<float>::Write lays it out.
    raw = np.frombuffer((tmp_path / "n.bin").read_bytes()[len(b"5&7&3&"):], "<f4")
    np.testing.assert_array_equal(raw[:35].reshape(7, 5), normals[..., 0])


def test_planes_are_uniform_in_inverse_depth():
    planes = inverse_depth_planes(1.0, 4.0, 5)
    assert planes[0] == pytest.approx(1.0) and planes[-1] == pytest.approx(4.0)
    assert np.allclose(np.diff(1.0 / planes), (1 / 4 - 1) / 4)
    with pytest.raises(ValueError):
        inverse_depth_planes(2.0, 1.0, 5)


def test_normals_of_a_tilted_plane():
    """A plane z = 2 + 0.5 x (camera frame) has normal (0.5, 0, -1)/|.| facing the camera."""
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    ys, xs = np.mgrid[0:48, 0:64]
    rx = (xs + 0.5 - 32) / 100.0  # ray x/z
    depth = (2.0 / (1 - 0.5 * rx)).astype(np.float32)
    n = normals_from_depth(depth, K)
    inner = n[10:-10, 10:-10].reshape(-1, 3)
    expected = np.array([0.5, 0.0, -1.0]) / np.linalg.norm([0.5, 0.0, -1.0])
    assert np.all(inner @ expected > 0.999)


def test_dense_matches_the_true_surface_and_resumes(scene, tmp_path):
    ws = workspace_of(scene, tmp_path / "ws")
    before = digest_tree(scene["images"])
    result = dense(ws, DenseOptions(**FAST))
    d = ws.dense_paths
    assert result.depth_maps == 6 and result.depth_maps_skipped == 0
    assert result.dense_points == vertex_count(d.fused) > 5000
    scores = cloud_scores(points_of(d.fused), scene["truth"], scene["tau"])
    assert scores["accuracy"] >= 0.95 and scores["f1"] >= 0.90, scores
    # Every sweep depth is inside the planned range and the maps are the undistorted size.
    depth = read_colmap_array(d.depth_map("view00.png"))
    assert depth.shape == (240, 320) and (depth > 0).mean() > 0.5
    # Colours come from the (original) images: a point's colour is that of its pixel in view 0.
    v, view = read_vertices(d.fused), scene["views"][0]
    cam = points_of(d.fused) @ view.R.T + view.t
    uv = cam @ view.K.T
    col, row = (uv[:, 0] / uv[:, 2]).astype(int), (uv[:, 1] / uv[:, 2]).astype(int)
    inside = (col >= 0) & (col < 320) & (row >= 0) & (row < 240) & (cam[:, 2] > 0)
    seen = inside.copy()
    seen[inside] = np.abs(view.depth[row[inside], col[inside]] - cam[inside, 2]) < 0.01
    rgb = np.stack([v["red"], v["green"], v["blue"]], axis=1)[seen].astype(int)
    error = np.abs(rgb - view.image[row[seen], col[seen]].astype(int))
    assert seen.sum() > 2000 and np.median(error) <= 10

    # A rerun reuses everything: same cloud, fusion not rerun.
    stamp = d.fused.stat().st_mtime_ns
    again = dense(ws, DenseOptions(**FAST))
    assert again.depth_maps_skipped == 6 and again.dense_points == result.dense_points
    assert d.fused.stat().st_mtime_ns == stamp

    # A lost map is recomputed alone, then fusion reruns.
    d.depth_map("view03.png").unlink()
    third = dense(ws, DenseOptions(**FAST))
    assert third.depth_maps_skipped == 5 and d.depth_map("view03.png").exists()
    assert d.fused.stat().st_mtime_ns != stamp
    assert abs(third.dense_points - result.dense_points) <= 0.01 * result.dense_points

    # A fusion option reruns fusion only; a stereo option recomputes the maps.
    looser = dense(ws, DenseOptions(**FAST, min_num_pixels=2))
    assert looser.depth_maps_skipped == 6 and looser.dense_points > third.dense_points
    wider = dense(ws, DenseOptions(**FAST, window=9))
    assert wider.depth_maps_skipped == 0
    assert digest_tree(scene["images"]) == before
    assert ws.options_path.read_text().count("[dense]") == 1


@pytest.mark.slow
def test_quality_filters_with_the_neighbours_and_meshes(scene, tmp_path):
    ws = workspace_of(scene, tmp_path / "ws")
    result = dense(ws, DenseOptions(**FAST, quality="quality", mesh=True))
    d = ws.dense_paths
    for name in ("view00.png", "view05.png"):
        photometric = read_colmap_array(d.depth_map(name))
        geometric = read_colmap_array(d.depth_map(name, "geometric"))
        kept = geometric > 0
        # The check only removes depths; the kept ones are unchanged.
        assert kept.sum() < (photometric > 0).sum()
        np.testing.assert_array_equal(geometric[kept], photometric[kept])
    scores = cloud_scores(points_of(d.fused), scene["truth"], scene["tau"])
    assert scores["f1"] >= 0.90, scores
    assert result.mesh_vertices == vertex_count(d.mesh) > 1000
    mesh = points_of(d.mesh)
    lo, hi = scene["truth"].min(axis=0) - 0.5, scene["truth"].max(axis=0) + 0.5
    assert np.mean(np.all((mesh >= lo) & (mesh <= hi), axis=1)) > 0.95
    # --texture reuses the maps and the mesh, and a rerun reuses the textured mesh.
    textured = DenseOptions(**FAST, quality="quality", texture=True, texture_size=512,
                            texture_faces=3000)
    assert dense(ws, textured).depth_maps_skipped == 6
    painted = texture(ws, textured)
    assert painted.views == 6 and painted.faces <= 3000 * 1.05 and d.textured_obj.exists()
    stamp = d.textured_glb.stat().st_mtime_ns
    assert dense(ws, textured).mesh_vertices == result.mesh_vertices
    assert texture(ws, textured) == painted
    assert d.textured_glb.stat().st_mtime_ns == stamp


def test_dense_cli_needs_a_sparse_model(tmp_path, sample_images):
    ws = tmp_path / "ws"
    Workspace.create(ws, sample_images)
    out = CliRunner().invoke(main, ["dense", "-w", str(ws)])
    assert out.exit_code == errors.WORKSPACE
    assert "no sparse model yet" in out.output and len(out.output.strip().splitlines()) == 1


def test_dense_cli_json(scene, tmp_path):
    import json

    ws = workspace_of(scene, tmp_path / "ws")
    out = CliRunner().invoke(main, ["dense", "-w", str(ws.root), "--json", "--max-image-size",
                                    "320", "--jobs", "2"])
    assert out.exit_code == 0, out.output
    summary = json.loads(out.stdout)
    assert summary["depth_maps"] == 6
    assert summary["dense_points"] == vertex_count(ws.dense_paths.fused) > 5000


def test_patchmatch_beats_the_sweep_on_depth_and_slant(scene):
    """On a view with known depth: PatchMatch seeded by the half-resolution sweep has a much
    smaller median depth error than the full-resolution sweep, and normals within a few
    degrees of the true surface's."""
    import cv2

    from cmapsfm.dense.patchmatch import sweep_then_patchmatch
    from cmapsfm.dense.stereo import filter_depth, plane_sweep

    def gray(view):
        return cv2.cvtColor(view.image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255

    ref, sources = reference_and_sources(scene, gray)
    true = ref.depth
    near, far = true[true > 0].min() * 0.8, true.max() * 1.25
    swept, score = plane_sweep(gray(ref), dense_K(ref.K), sources,
                               inverse_depth_planes(near, far, 80), window=7, best_k=2)
    swept = filter_depth(swept, score)
    depth, normals, pm_score = sweep_then_patchmatch(gray(ref), dense_K(ref.K), sources, near,
                                                     far)
    depth = filter_depth(depth, pm_score)

    def median_error(d):
        m = (d > 0) & (true > 0)
        assert m.mean() > 0.5
        return np.median(np.abs(d[m] - true[m]) / true[m])

    assert median_error(depth) < median_error(swept) / 3
    true_normals = normals_from_depth(true, dense_K(ref.K), smooth=0)
    both = (depth > 0) & np.any(true_normals != 0, axis=-1)
    cos = np.sum(normals[both] * true_normals[both], axis=-1)
    assert np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))) < 5


def test_noise_sigma_reads_the_noise_of_a_smooth_image():
    """Immerkaer's estimate finds the added noise's standard deviation under smooth shading,
    and nothing on a plane."""
    from cmapsfm.dense.stereo import noise_sigma

    y, x = np.mgrid[0:240, 0:320].astype(np.float32)
    smooth = 0.4 + 0.2 * np.sin(x / 40) * np.cos(y / 55) + x / 3200
    rng = np.random.default_rng(3)
    for sigma in (0.002, 0.01, 0.03):
        noisy = (smooth + rng.normal(0, sigma, smooth.shape)).astype(np.float32)
        assert noise_sigma(noisy) == pytest.approx(sigma, rel=0.1)
    assert noise_sigma((0.3 + x / 1000).astype(np.float32)) < 1e-5
    with pytest.raises(ValueError, match="float32"):
        noise_sigma(smooth.astype(np.float64))


def test_faint_texture_gets_depth_where_the_noise_allows(scene):
    """Murky views of the scene (8% of its contrast, under noise; half of each an empty flat
    colour, open water): the fixed contrast floor leaves most of the scene without depth; a
    floor from the image's own noise gives depth to most of it, accurate to 1%, and none to the
    open water."""
    import cv2

    from cmapsfm.dense.stereo import MAX_TEXTURE_FLOOR, filter_depth, plane_sweep, texture_floor

    rng = np.random.default_rng(5)

    def murky(view):
        g = 0.35 + 0.08 * cv2.cvtColor(view.image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255
        g[:, 160:] = 0.35
        return (g + rng.normal(0, 0.0015, g.shape)).astype(np.float32)

    ref, sources = reference_and_sources(scene, murky)
    image, true = murky(ref), ref.depth
    planes = inverse_depth_planes(true[true > 0].min() * 0.8, true.max() * 1.25, 80)
    floor = texture_floor(image, 1.0)
    assert floor < MAX_TEXTURE_FLOOR / 4
    assert texture_floor(image, 0.0) == MAX_TEXTURE_FLOOR
    found = {}
    for name, gate in (("fixed", MAX_TEXTURE_FLOOR), ("noise", floor)):
        depth, score = plane_sweep(image, dense_K(ref.K), sources, planes, min_texture=gate)
        found[name] = filter_depth(depth, score)
    seen = true > 0
    seen[:, 150:] = False  # the scene's half; the open water is from column 160 on

    def covered(d):
        return float(((d > 0) & seen).sum() / seen.sum())

    def median_error(d):
        m = (d > 0) & seen
        return float(np.median(np.abs(d[m] - true[m]) / true[m]))

    assert covered(found["noise"]) > max(0.5, 4 * covered(found["fixed"]))
    assert median_error(found["noise"]) < 0.01
    assert not (found["noise"][:, 170:] > 0).any()
