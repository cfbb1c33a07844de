"""A textured mesh from the Poisson mesh and the undistorted ORIGINAL images.

1. ``pycolmap.simplify_mesh`` (COLMAP's quadric edge collapse) down to ``texture_faces``
   faces, without degenerate or duplicated faces (Open3D's clean-up).
2. xatlas cuts the surface into charts and packs them on one square texture (Open3D's
   UVAtlas refuses the non-manifold vertices a Poisson mesh keeps where sheets touch).
3. Every texel is painted from the views that see it (Open3D's ray casting against the mesh),
   the sharpest, most frontal and nearest weighted most, blended where views are about as
   good (:func:`paint`), which hides the seams between them.
4. trimesh writes ``mesh.obj`` (with ``mesh.mtl`` and the texture PNG) and ``mesh.glb``.

Open3D, xatlas and trimesh are imported here only: the rest of cmapsfm runs without them.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..core import atomic
from ..core.colmap import pycolmap
from ..core.cost import CostMeter
from ..core.errors import OptionsError, TooFewMatchesError, WorkspaceError
from ..core.options import DenseOptions
from ..core.ply import face_count
from ..core.state import StageState
from ..core.workspace import DensePaths, ModelPaths, Workspace
from ..dense.stage import STEPS, stamp
from ..image.imageio import read_image, write_image
from ..model.report import save_report
from .ortho import nearest_fill

#: Most views painted from: spread evenly over the model's images in name order (each view
#: costs a ray cast per texel of the charts, and its photo is held in memory).
MAX_VIEWS = 120
#: Texels between charts, and xatlas's cost limit of growing a chart (its default 2 cut a
#: 30,000-face Poisson mesh of the samples into 2,666 charts in 23 s, 16 into 2,428 in 14 s).
GUTTER, CHART_MAX_COST = 2, 16.0
#: Width of ``preview.jpg`` (the rendering and the photo side by side).
PREVIEW_WIDTH = 1600
#: Exponent of the views' weights when they share a texel: a view with twice another's weight
#: counts 16 times as much, so a texel is mostly its best view's, and views within a few tens
#: of percent of each other blend.
BLEND_POWER = 4
#: A ray from a camera to a texel that first meets the surface this close to the texel (as a
#: fraction of the way) sees it.
VISIBLE_TOLERANCE = 1e-3
#: Width of the lookup maps :func:`_bilinear` folds a list of positions into.
REMAP_WIDTH = 4096


@dataclass
class TextureResult:
    """The textured mesh: its files, size, the views painted from, and each step's seconds."""

    obj: Path
    glb: Path
    faces: int
    vertices: int
    charts: int
    texture_size: int
    views: int
    covered: float  # share of the chart texels some view painted
    preview_view: str  # the view whose camera ``preview.jpg`` renders from
    seconds: dict

    def summary(self) -> dict:
        """The ``--json`` object's ``textured`` entry."""
        return {"obj": str(self.obj), "glb": str(self.glb), "faces": self.faces,
                "texture_size": self.texture_size, "views": self.views}


def open3d():
    """Open3D, or a one-line :class:`OptionsError` (``--texture`` cannot run here) saying what
    is missing."""
    try:
        import open3d as o3d
    except ImportError as err:
        hint = (" (install the Debian package libusb-1.0-0)" if "libusb" in str(err)
                else " (pip install open3d-cpu)")
        raise OptionsError(f"textured meshes need Open3D, which failed to import: {err}"
                           f"{hint}") from None
    return o3d


def texture(ws: Workspace, opts: DenseOptions | None = None) -> TextureResult:
    """The ``--texture`` step after ``dense``: simplify, unwrap and paint dense's mesh, unless
    done for this mesh, these cameras and settings (recorded with dense's steps, so a new mesh
    forgets it); the record in ``dense/textured/texture.json``, and in the report's dense part
    beside dense's own steps.

    Raises
    ------
    WorkspaceError
        No mesh yet (``dense --mesh``), or an empty one after simplification.
    """
    opts = opts or DenseOptions()
    d = ws.dense_paths
    if not d.mesh.exists():
        raise WorkspaceError("no mesh yet: run 'cmapsfm dense -w WS --texture' first", d.mesh)
    state = StageState.load(d.state_file, STEPS)
    recipe = {"mesh": stamp(d.mesh), "cameras": stamp(ModelPaths.images_file(d.sparse)),
              "faces": opts.texture_faces, "size": opts.texture_size}
    costs = CostMeter(prefix="dense")
    with costs.stage("texture"):
        if not state.current("texture", recipe) or not d.texture_report.exists() or \
                not d.textured_glb.exists():
            texture_mesh(d, opts)
            state.record("texture", recipe)
    record = atomic.read_json(d.texture_report)
    result = TextureResult(**{**record, "obj": Path(record["obj"]), "glb": Path(record["glb"])})
    paths = ws.models()
    report = paths.load_report()
    if report.get("dense"):
        part = {**report["dense"], "textured": result.summary()}
        part["stages"] = {**part.get("stages", {}), "texture": vars(costs.stages["texture"])}
        save_report(paths, "dense", {"dense_points": report.get("dense_points"), "dense": part})
    return result


def texture_mesh(d: DensePaths, opts: DenseOptions) -> TextureResult:
    """Simplify, unwrap and paint ``d.mesh`` from ``d.images`` seen by the cameras of
    ``d.sparse``; write ``d.textured_dir`` (replacing it whole, atomically).

    Raises
    ------
    WorkspaceError
        No mesh, or an empty one after simplification.
    OptionsError
        Open3D cannot be imported.
    """
    o3d = open3d()
    clock = _Clock()
    with tempfile.TemporaryDirectory(prefix="cmapsfm-texture-") as tmp:
        simplified = Path(tmp) / "simplified.ply"
        simplify(d.mesh, simplified, opts.texture_faces)
        vertices, faces = clean_mesh(o3d, simplified)
    clock.lap("simplify")
    uvs, charts = atlas(vertices, faces, opts.texture_size)
    clock.lap("atlas")
    mesh = _tensor_mesh(o3d, vertices, faces)
    mesh.triangle.texture_uvs = o3d.core.Tensor(uvs)
    views = painting_views(pycolmap.Reconstruction(str(d.sparse)))
    photos = [rgb8(read_image(d.images / im.name)) for im in views]
    texture, painted = paint(o3d, mesh, views, photos, opts.texture_size)
    clock.lap("paint")
    covered = _covered(painted, uvs)
    write_textured(d, vertices.astype(np.float64), faces.astype(np.int64),
                   uvs.astype(np.float64), texture)
    clock.lap("write")
    shown = views[len(views) // 2]
    write_image(d.texture_preview, _preview(vertices, faces, uvs, texture, shown,
                                            photos[len(views) // 2]))
    clock.lap("preview")
    result = TextureResult(obj=d.textured_obj, glb=d.textured_glb, faces=len(faces),
                           vertices=len(vertices), charts=int(charts),
                           texture_size=opts.texture_size, views=len(views), covered=covered,
                           preview_view=shown.name, seconds=clock.seconds)
    atomic.write_json(d.texture_report, {k: str(v) if isinstance(v, Path) else v
                                         for k, v in asdict(result).items()})
    return result


def simplify(mesh: Path, out: Path, faces: int) -> None:
    """``mesh`` with at most about ``faces`` faces (COLMAP's QEM), into ``out``."""
    have = face_count(mesh)
    if have == 0:
        raise WorkspaceError("the mesh has no faces (try --mesh-depth 8 or --mesh-trim 0)", mesh)
    if have <= faces:
        shutil.copyfile(mesh, out)
        return
    options = pycolmap.MeshSimplificationOptions()
    options.target_face_ratio = faces / have
    pycolmap.simplify_mesh(mesh, out, options)


def clean_mesh(o3d, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float32, faces (F, 3) uint32)`` of ``path`` without degenerate or
    duplicated faces and unused vertices."""
    legacy = o3d.io.read_triangle_mesh(str(path))
    legacy.remove_degenerate_triangles()
    legacy.remove_duplicated_triangles()
    legacy.remove_duplicated_vertices()
    legacy.remove_unreferenced_vertices()
    if len(legacy.triangles) == 0:
        raise WorkspaceError("no face of the mesh is left to texture", path)
    return np.asarray(legacy.vertices, np.float32), np.asarray(legacy.triangles, np.uint32)


def atlas(vertices: np.ndarray, faces: np.ndarray, size: int) -> tuple[np.ndarray, int]:
    """Per-corner texture coordinates ``(F, 3, 2)`` in [0, 1] of charts packed (xatlas) into
    a ``size`` x ``size`` texture, and the number of charts."""
    import xatlas

    packer = xatlas.Atlas()
    packer.add_mesh(vertices, faces)
    packing = xatlas.PackOptions()
    packing.resolution = size
    packing.padding = GUTTER
    packing.bilinear = True
    charting = xatlas.ChartOptions()
    charting.max_cost = CHART_MAX_COST
    packer.generate(charting, packing)
    _, corners, uvs = packer[0]
    return uvs[corners].astype(np.float32), int(packer.chart_count)


def paint(o3d, mesh, views: list, photos: list[np.ndarray], size: int
          ) -> tuple[np.ndarray, np.ndarray]:
    """The ``(size, size, 3)`` uint8 texture of ``mesh`` (an Open3D tensor mesh with
    ``texture_uvs``) painted from ``photos`` (RGB uint8, undistorted) of the registered
    ``views``, and the ``(size, size)`` mask of the texels some view saw.

    A texel's colour blends the views that see it (a ray from the camera meets the surface
    first there), each weighted by ``(sharpness * cos / distance**2) ** BLEND_POWER``: the
    sharpest view whose pixel covers the least surface there dominates, and views about as
    good share the texel, which hides the seams between them. Texels no view saw take the
    nearest painted texel's colour (bilinear lookups at a chart's edge stay on its colours).
    """
    mesh.compute_vertex_normals()
    baked = mesh.bake_vertex_attr_textures(size, {"positions", "normals"}, margin=GUTTER,
                                           fill=np.nan, update_material=False)
    positions = baked["positions"].numpy().astype(np.float64)
    normals = baked["normals"].numpy().astype(np.float64)
    chart = np.isfinite(positions[..., 0])
    xyz, normal = positions[chart], normals[chart]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    total = np.zeros((len(xyz), 3))
    weights = np.zeros(len(xyz))
    sharp = np.array([_sharpness(photo) for photo in photos])
    centres = np.array([view.projection_center() for view in views])
    reference = float(np.median(np.linalg.norm(xyz - centres.mean(axis=0), axis=1)))
    for view, photo, sharpness in zip(views, photos, sharp / sharp.max()):
        weight, x, y = _seen_from(scene, o3d, view, xyz, normal, max(reference, 1e-12))
        weight *= sharpness
        seen = weight > 0
        colour = _bilinear(photo, x[seen], y[seen])
        w = weight[seen] ** BLEND_POWER
        total[seen] += w[:, None] * colour
        weights[seen] += w
    texture = np.zeros((size, size, 3), np.uint8)
    painted = np.zeros((size, size), bool)
    seen = weights > 0
    texture[chart] = np.clip(total / np.maximum(weights, 1e-300)[:, None] + 0.5, 0, 255)
    painted[chart] = seen
    return nearest_fill((texture,), painted)[0][0], painted


def _seen_from(scene, o3d, view, xyz: np.ndarray, normal: np.ndarray, reference: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per texel: its weight from ``view`` (cos * (reference / distance)**2, the same
    ``reference`` for every view so that weights compare across views; 0 where unseen) and its
    pixel position (OpenCV's: centres at integers)."""
    rotation = view.cam_from_world().rotation.matrix()
    centre = np.asarray(view.projection_center())
    rays = xyz - centre
    hit = scene.cast_rays(o3d.core.Tensor(np.hstack([np.broadcast_to(centre, rays.shape), rays])
                                          .astype(np.float32)))
    unoccluded = hit["t_hit"].numpy() > 1 - VISIBLE_TOLERANCE  # the texel is the first hit
    camera = rays @ rotation.T
    depth = camera[:, 2]
    camera_model = view.camera
    with np.errstate(divide="ignore", invalid="ignore"):
        pixels = (camera[:, :2] / depth[:, None]) * [camera_model.focal_length_x,
                                                     camera_model.focal_length_y] \
            + [camera_model.principal_point_x, camera_model.principal_point_y]
    x, y = pixels[:, 0] - 0.5, pixels[:, 1] - 0.5
    inside = (depth > 0) & (x >= 0) & (y >= 0) & (x <= camera_model.width - 1) & \
        (y <= camera_model.height - 1)
    distance = np.linalg.norm(rays, axis=1)
    cosine = np.abs(np.einsum("ij,ij->i", normal, rays)) / np.maximum(distance, 1e-12)
    weight = np.where(unoccluded & inside, cosine * (reference / np.maximum(distance, 1e-12))
                      ** 2, 0.0)
    return weight, x, y


def _bilinear(photo: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``photo`` (H, W, 3) at the float pixel positions ``x, y`` (inside), as (N, 3) floats."""
    import cv2

    n = len(x)
    if n == 0:
        return np.zeros((0, 3))
    rows = -(-n // REMAP_WIDTH)  # remap's maps are images: fewer than 32,767 on a side
    maps = [np.resize(np.asarray(v, np.float32), rows * REMAP_WIDTH).reshape(rows, REMAP_WIDTH)
            for v in (x, y)]
    out = cv2.remap(photo, maps[0], maps[1], cv2.INTER_LINEAR)
    return out.reshape(-1, 3)[:n].astype(np.float64)


def _sharpness(photo: np.ndarray) -> float:
    """The photo's detail: variance of its Laplacian over that of the image itself (so a
    low-contrast photo is not taken for a blurred one)."""
    import cv2

    gray = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return float(cv2.Laplacian(gray, cv2.CV_32F).var() / max(gray.var(), 1e-6))


def _tensor_mesh(o3d, vertices: np.ndarray, faces: np.ndarray):
    """An Open3D tensor mesh of ``vertices`` (V, 3) and ``faces`` (F, 3)."""
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, np.int32))
    return mesh


def painting_views(model) -> list:
    """The registered images texturing paints from: all, or :data:`MAX_VIEWS` spread evenly
    in name order."""
    posed = sorted((im for im in model.images.values() if im.has_pose), key=lambda im: im.name)
    if not posed:
        raise TooFewMatchesError("the undistorted model has no registered image")
    if len(posed) > MAX_VIEWS:
        keep = np.linspace(0, len(posed) - 1, MAX_VIEWS).round().astype(int)
        posed = [posed[k] for k in sorted(set(keep))]
    return posed


def rgb8(image: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of a gray, RGB or RGBA image, 8 or 16 bits, C-contiguous."""
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 or uint16 image, got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def pixel_index_intrinsic(K: np.ndarray) -> np.ndarray:
    """``K`` (COLMAP's: pixel ``i`` spans ``i..i+1``) for Open3D, whose rays and lookups put
    pixel ``i``'s centre at ``i``: the principal point half a pixel back."""
    return np.asarray(K, np.float64) - [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]


def render_textured(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
                    texture: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray,
                    width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The textured mesh seen by a pinhole camera, by ray casting (Open3D).

    ``vertices`` (V, 3), ``faces`` (F, 3), ``uvs`` (F, 3, 2) in OBJ's convention (v up),
    ``texture`` (S, S, 3) uint8, ``K`` 3x3 (COLMAP's pixel centres at +0.5),
    ``cam_from_world`` 3x4. Returns the ``(height, width, 3)`` float32 image in 0..255
    (bilinear texture lookups) and the ``(height, width)`` bool mask of pixels on the mesh.
    """
    import cv2

    if uvs.shape != (len(faces), 3, 2) or texture.ndim != 3:
        raise ValueError("uvs must be (F, 3, 2) and texture (S, S, 3)")
    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(_tensor_mesh(o3d, vertices, faces))
    extrinsic = np.vstack([cam_from_world, [0, 0, 0, 1]])
    hit = scene.cast_rays(o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(pixel_index_intrinsic(K)), o3d.core.Tensor(extrinsic), width, height))
    ids = hit["primitive_ids"].numpy()
    mask = ids != scene.INVALID_ID
    face = np.where(mask, ids, 0)
    barycentric = hit["primitive_uvs"].numpy()
    b1, b2 = barycentric[..., 0], barycentric[..., 1]
    uv = ((1 - b1 - b2)[..., None] * uvs[face, 0] + b1[..., None] * uvs[face, 1]
          + b2[..., None] * uvs[face, 2])
    size_y, size_x = texture.shape[:2]
    image = cv2.remap(texture.astype(np.float32), (uv[..., 0] * size_x - 0.5).astype(np.float32),
                      ((1 - uv[..., 1]) * size_y - 0.5).astype(np.float32), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE)
    image[~mask] = 0
    return image, mask


def _preview(vertices, faces, uvs, texture, view, photo: np.ndarray) -> np.ndarray:
    """The mesh rendered from ``view``'s camera beside its ``photo``, at most 1600 px wide."""
    import cv2

    camera = view.camera
    rendered, _ = render_textured(vertices, faces, uvs, texture, camera.calibration_matrix(),
                                  view.cam_from_world().matrix(), camera.width, camera.height)
    pair = np.hstack([np.clip(rendered + 0.5, 0, 255).astype(np.uint8), photo])
    scale = min(1.0, PREVIEW_WIDTH / pair.shape[1])
    return cv2.resize(pair, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)


def _covered(painted: np.ndarray, uvs: np.ndarray) -> float:
    """Share of the texels inside the charts that some view painted."""
    import cv2

    size = painted.shape[0]
    charts = np.zeros(painted.shape, np.uint8)
    corners = np.round(np.stack([uvs[..., 0], 1 - uvs[..., 1]], -1) * size - 0.5)
    cv2.fillPoly(charts, list(corners.astype(np.int32)), 1)
    inside = charts > 0
    return float((painted & inside).sum() / max(int(inside.sum()), 1))


def textured_trimesh(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
                     texture: np.ndarray):
    """A trimesh with one vertex per distinct (position, uv) corner.

    ``vertices`` (V, 3) float, ``faces`` (F, 3) int, ``uvs`` (F, 3, 2) per-corner texture
    coordinates in [0, 1] (OBJ's convention: v up), ``texture`` (S, S, 3) uint8 RGB.
    """
    import trimesh
    from PIL import Image

    if uvs.shape != (len(faces), 3, 2):
        raise ValueError(f"uvs must be (F, 3, 2) for {len(faces)} faces, got {uvs.shape}")
    corners = vertices[faces].reshape(-1, 3)
    visual = trimesh.visual.TextureVisuals(
        uv=uvs.reshape(-1, 2), material=trimesh.visual.material.SimpleMaterial(
            image=Image.fromarray(texture), diffuse=(255, 255, 255, 255)))
    mesh = trimesh.Trimesh(corners, np.arange(len(corners)).reshape(-1, 3), visual=visual,
                           process=False)
    mesh.merge_vertices()  # shared corners with the same uv become one vertex again
    return mesh


def write_textured(d: DensePaths, vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
                   texture: np.ndarray) -> None:
    """``d.textured_dir``: ``mesh.obj`` with ``mesh.mtl`` and its texture PNG, and
    ``mesh.glb``, replacing the folder whole."""
    import trimesh

    mesh = textured_trimesh(vertices, faces, uvs, texture)
    staging = d.staging(d.textured_dir)
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        obj, files = trimesh.exchange.obj.export_obj(
            mesh, include_texture=True, write_texture=False, mtl_name="mesh.mtl",
            return_texture=True)
        for name, data in files.items():  # the MTL and its texture PNG
            (staging / name).write_bytes(data)
        (staging / "mesh.obj").write_text(obj, encoding="utf-8")
        (staging / "mesh.glb").write_bytes(mesh.export(file_type="glb"))
        atomic.replace_dir(staging, d.textured_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


class _Clock:
    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, step: str) -> None:
        now = time.perf_counter()
        self.seconds[step] = round(now - self._last, 3)
        self._last = now
