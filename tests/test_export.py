"""Exports other tools read, each read back by an independent reader: pycolmap for the COLMAP
layout, plain JSON and NumPy for nerfstudio's transforms.json, plyfile for the PLY."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from plyfile import PlyData

from cmapsfm.cli import main
from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.workspace import Workspace
from cmapsfm.testing import make_scene

#: Three undistortions of the scene: heavy enough for the slow suite.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """The ray-cast test scene (6 views) with its exact sparse model as the workspace's."""
    root = tmp_path_factory.mktemp("export")
    images, model, _ = make_scene(root / "scene", views=6)
    ws = Workspace.create(root / "ws", images)
    shutil.copytree(model, ws.sparse_model_dir(0))
    return ws


def export(ws, fmt: str, *extra):
    result = CliRunner().invoke(main, ["export", "-w", str(ws.root), "--format", fmt, "--json",
                                       *extra])
    assert result.exit_code == 0, result.stderr
    return json.loads(result.stdout)


def test_colmap_layout_reads_back_with_pycolmap(workspace):
    summary = export(workspace, "colmap", "--max-image-size", "400")
    model = pycolmap.Reconstruction(str(workspace.export_file("sparse", "0")))
    original = pycolmap.Reconstruction(str(workspace.sparse_model_dir(0)))
    assert model.num_reg_images() == original.num_reg_images() == summary["images"]
    assert model.num_points3D() == original.num_points3D()
    assert {c.model.name for c in model.cameras.values()} == {"PINHOLE"}
    for image in model.images.values():  # every undistorted image is there, at the size
        path = workspace.export_file("images", image.name)
        camera = model.cameras[image.camera_id]
        assert path.is_file() and max(camera.width, camera.height) <= 400


def test_nerfstudio_transforms_reproject_the_sparse_points(workspace):
    export(workspace, "nerfstudio")
    data = json.loads(workspace.export_file("transforms.json").read_text())
    model = pycolmap.Reconstruction(str(workspace.export_file("sparse", "0")))
    assert len(data["frames"]) == model.num_reg_images()
    by_name = {im.name: im for im in model.images.values()}
    errors = []
    for frame in data["frames"]:
        assert (workspace.export_dir / frame["file_path"]).is_file()
        image = by_name[frame["file_path"].split("/", 1)[1]]
        c2w = np.array(frame["transform_matrix"])
        assert np.allclose(c2w[3], [0, 0, 0, 1]) and np.isclose(np.linalg.det(c2w[:3, :3]), 1)
        w2c = np.linalg.inv(c2w)
        for p2d in image.points2D:
            if not p2d.has_point3D():
                continue
            x = w2c @ np.append(model.points3D[p2d.point3D_id].xyz, 1.0)
            assert x[2] < 0  # OpenGL: the camera looks down -z
            u = frame["cx"] + frame["fl_x"] * x[0] / -x[2]
            v = frame["cy"] - frame["fl_y"] * x[1] / -x[2]
            errors.append(np.hypot(u - p2d.xy[0], v - p2d.xy[1]))
    assert len(errors) > 100 and np.median(errors) < 1.0 and np.max(errors) < 8.0


def test_ply_holds_the_coloured_points_and_the_camera_centres(workspace):
    summary = export(workspace, "ply")
    ply = PlyData.read(str(workspace.export_file("sparse.ply")))
    vertex = ply["vertex"]
    model = pycolmap.Reconstruction(str(workspace.sparse_model_dir(0)))
    cameras = vertex["camera"] == 1
    assert cameras.sum() == model.num_reg_images() == summary["images"]
    assert (~cameras).sum() == model.num_points3D() == summary["points"]
    centres = np.stack([vertex["x"], vertex["y"], vertex["z"]], 1)[cameras]
    truth = np.array(sorted(tuple(im.projection_center()) for im in model.images.values()))
    np.testing.assert_allclose(np.array(sorted(map(tuple, centres))), truth, atol=1e-4)
    point = next(iter(model.points3D.values()))
    row = np.argmin(np.linalg.norm(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1)
                                   - point.xyz, axis=1))
    assert tuple(vertex[row][k] for k in ("red", "green", "blue")) == tuple(point.color)
