"""The textured mesh: the ray-cast scene's exact surface painted from six of its views must,
seen from a seventh view it never saw, look like that view's image; the OBJ and GLB open in
independent readers (trimesh, pygltflib) with their texture."""

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from cmapsfm.cli import main
from cmapsfm.core.meshes import transform_glb, transform_obj
from cmapsfm.core.options import DenseOptions
from cmapsfm.core.similarity import Similarity
from cmapsfm.core.workspace import Workspace
from cmapsfm.survey.texture import render_textured, texture_mesh, textured_trimesh
from cmapsfm.testing import make_scene, scene_mesh

PAINTED = [-35, -20, -5, 15, 25, 35]
HELD_OUT = 5.0  # degrees on the same arc: between two painted views, seen by neither


def _psnr(image: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> float:
    err = ((image.astype(np.float64) - reference.astype(np.float64)) ** 2)[mask].mean()
    return float(10 * np.log10(255 ** 2 / err))


def _write_mesh(path, vertices, faces) -> None:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(trimesh.Trimesh(vertices, faces, process=False).export(file_type="ply"))


@pytest.fixture(scope="module")
def textured(tmp_path_factory):
    """The scene's views as the dense stage leaves them (undistorted images, PINHOLE model)
    and its exact surface as ``dense/mesh.ply``, textured."""
    root = tmp_path_factory.mktemp("texture")
    images, model, _ = make_scene(root / "scene", angles=PAINTED)
    _, _, held = make_scene(root / "held", angles=[HELD_OUT])
    ws = Workspace.create(root / "ws", images)
    shutil.copytree(model, ws.sparse_model_dir(0))
    d = ws.dense_paths
    shutil.copytree(images, d.images)
    shutil.copytree(model, d.sparse)
    _write_mesh(d.mesh, *scene_mesh(cells=16))
    result = texture_mesh(d, DenseOptions(mesh=True, texture=True, texture_size=1024,
                                          texture_faces=2000))
    return ws, result, held[0]


def _read_obj(path):
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    texture = np.asarray(mesh.visual.material.image.convert("RGB"))
    uvs = mesh.visual.uv[mesh.faces]
    return mesh.vertices, mesh.faces, uvs, texture


def test_the_textured_mesh_seen_from_a_held_out_view_looks_like_its_image(textured):
    ws, result, held = textured
    vertices, faces, uvs, texture = _read_obj(result.obj)
    assert texture.shape == (1024, 1024, 3) and len(faces) == result.faces
    assert result.faces <= 2000 * 1.05  # simplified (the exact surface has 6,144 faces)
    h, w = held.image.shape[:2]
    image, mask = render_textured(vertices, faces, uvs, texture, held.K,
                                  np.hstack([held.R, held.t[:, None]]), w, h)
    on_surface = mask & (held.depth > 0)
    assert on_surface.mean() > 0.6 and (mask == (held.depth > 0)).mean() > 0.98
    psnr = _psnr(image, held.image, on_surface)
    print(f"held-out PSNR {psnr:.1f} dB")
    # Against the best flat colour per texture: the texture's detail, not its tint, is judged.
    flat = np.zeros_like(held.image, np.float64)
    for c in range(3):
        flat[..., c][on_surface] = np.median(held.image[..., c][on_surface])
    assert psnr > 24 and psnr > _psnr(flat, held.image, on_surface) + 8, psnr
    record = json.loads(ws.dense_paths.texture_report.read_text())
    assert record["views"] == len(PAINTED)
    assert 0.9 < record["covered"] <= 1.0


def test_the_glb_holds_the_mesh_and_its_texture_for_another_reader(textured):
    import io

    import pygltflib
    from PIL import Image

    _, result, _ = textured
    gltf = pygltflib.GLTF2().load_binary(str(result.glb))
    primitive = gltf.meshes[0].primitives[0]
    assert gltf.accessors[primitive.indices].count == 3 * result.faces
    assert gltf.accessors[primitive.attributes.TEXCOORD_0].count == \
        gltf.accessors[primitive.attributes.POSITION].count
    material = gltf.materials[primitive.material]
    image = gltf.images[gltf.textures[material.pbrMetallicRoughness.baseColorTexture.index]
                        .source]
    view = gltf.bufferViews[image.bufferView]
    blob = gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    with Image.open(io.BytesIO(blob)) as png:
        assert png.size == (1024, 1024)


def test_textured_trimesh_rejects_uvs_of_another_shape():
    vertices, faces = scene_mesh(cells=1)
    with pytest.raises(ValueError, match="uvs"):
        textured_trimesh(vertices, faces, np.zeros((len(faces), 2)), np.zeros((4, 4, 3), np.uint8))


def _glb_positions(path):
    import pygltflib

    gltf = pygltflib.GLTF2().load_binary(str(path))
    accessor = gltf.accessors[gltf.meshes[0].primitives[0].attributes.POSITION]
    view = gltf.bufferViews[accessor.bufferView]
    start = (view.byteOffset or 0) + (accessor.byteOffset or 0)
    values = np.frombuffer(gltf.binary_blob(), "<f4", 3 * accessor.count, start)
    return values.reshape(-1, 3), np.array(accessor.min), np.array(accessor.max)


def test_a_scale_moves_the_vertices_and_keeps_the_texture(textured, tmp_path):
    _, result, _ = textured
    before = _read_obj(result.obj)
    transform_obj(result.obj, Similarity(2.5), tmp_path / "mesh.obj")
    for name in ("mesh.mtl", *(p.name for p in result.obj.parent.glob("*.png"))):
        shutil.copy(result.obj.parent / name, tmp_path / name)
    after = _read_obj(tmp_path / "mesh.obj")
    assert np.allclose(after[0], 2.5 * before[0], rtol=1e-6)
    assert np.array_equal(after[1], before[1]) and np.allclose(after[2], before[2])
    assert np.array_equal(after[3], before[3])
    transform_glb(result.glb, Similarity(2.5), tmp_path / "mesh.glb")
    xyz, lo, hi = _glb_positions(result.glb)
    xyz2, lo2, hi2 = _glb_positions(tmp_path / "mesh.glb")
    assert np.allclose(xyz2, 2.5 * xyz, rtol=1e-6) and np.allclose(xyz2.min(0), lo2)
    assert np.allclose(lo2, 2.5 * lo) and np.allclose(hi2, 2.5 * hi)
    with pytest.raises(Exception, match="binary glTF"):
        transform_glb(result.obj, Similarity(2.0), tmp_path / "bad.glb")
    # a whole similarity, as control points give: turned, moved, its bounds made again
    from scipy.spatial.transform import Rotation

    move = Similarity(0.7, Rotation.from_euler("zyx", [30, -10, 5], degrees=True).as_matrix(),
                      np.array([100.0, -20.0, 3.0]))
    transform_glb(result.glb, move, tmp_path / "moved.glb")
    xyz3, lo3, hi3 = _glb_positions(tmp_path / "moved.glb")
    assert np.allclose(xyz3, move.points(xyz), atol=1e-4)
    assert np.allclose(lo3, xyz3.min(0)) and np.allclose(hi3, xyz3.max(0))
    transform_obj(result.obj, move, tmp_path / "moved.obj")
    moved = (tmp_path / "moved.obj").read_text().splitlines()
    assert np.allclose([[float(v) for v in ln.split()[1:4]] for ln in moved if ln[:2] == "v "],
                       move.points(before[0]), atol=1e-9)


def test_export_glb_and_obj_hand_on_the_textured_mesh(textured):
    ws, result, _ = textured
    for fmt, name in (("glb", "mesh.glb"), ("obj", "mesh.obj")):
        done = CliRunner().invoke(main, ["export", "-w", str(ws.root), "--format", fmt,
                                         "--json"])
        assert done.exit_code == 0, done.stderr
        assert ws.export_file(name).read_bytes() == (result.obj.parent / name).read_bytes()
    assert _read_obj(ws.export_file("mesh.obj"))[3].shape == (1024, 1024, 3)


def test_the_page_shows_the_textured_mesh_beside_a_photo(textured):
    ws, result, _ = textured
    done = CliRunner().invoke(main, ["report", "-w", str(ws.root)])
    assert done.exit_code == 0, done.stderr
    page = ws.report_html.read_text()
    assert 'id="textured-mesh"' in page and f"{result.faces:,} faces" in page
    assert result.preview_view in page
