"""A ray-cast scene with known geometry, for testing and benchmarking dense reconstruction.

A textured floor and back wall, a box on the floor and a slanted panel, seen by ``views``
cameras on an arc. Everything is exact: the true depth of every pixel is known, and the sparse
model (cameras, poses, points with tracks) is written as COLMAP would have estimated it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .core.colmap import pycolmap
from .image.imageio import write_image


@dataclass(frozen=True)
class Rect:
    """A textured rectangle ``origin + a u + b v`` for ``a, b`` in [0, 1]."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    texture: int  # index of its texture

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)


def scene_rects() -> list[Rect]:
    """The scene, in metres: floor 4 x 3, wall 4 x 2, a 0.8 m box and a slanted 1 m panel."""
    a = np.array
    rects = [Rect(a([-2.0, 0.0, 0.0]), a([4.0, 0.0, 0.0]), a([0.0, 3.0, 0.0]), 0),   # floor z=0
             Rect(a([-2.0, 3.0, 0.0]), a([4.0, 0.0, 0.0]), a([0.0, 0.0, 2.0]), 1)]   # wall y=3
    o, s = a([-0.9, 1.2, 0.0]), 0.8  # box
    ex, ey, ez = a([s, 0, 0.0]), a([0, s, 0.0]), a([0, 0, s])
    rects += [Rect(o + ez, ex, ey, 2), Rect(o, ex, ez, 3), Rect(o, ez, ey, 4),
              Rect(o + ex, ey, ez, 5), Rect(o + ey, ez, ex, 6)]
    rects.append(Rect(a([0.4, 1.0, 0.1]), a([0.9, 0.3, 0.0]), a([0.0, 0.35, 0.9]), 7))  # panel
    return rects


def scene_mesh(rects: list[Rect] | None = None, cells: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The scene's exact surface as a triangle mesh: ``(vertices (V, 3), faces (F, 3))``, each
    rectangle a grid of ``cells`` x ``cells`` quads, two triangles each."""
    rects = scene_rects() if rects is None else rects
    a, b = (g.reshape(-1, 1) for g in np.meshgrid(np.linspace(0, 1, cells + 1),
                                                    np.linspace(0, 1, cells + 1), indexing="ij"))
    grid = np.arange((cells + 1) ** 2).reshape(cells + 1, cells + 1)
    quads = np.stack([grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]], -1)
    quads = quads.reshape(-1, 4)
    vertices, faces = [], []
    for k, rect in enumerate(rects):
        vertices.append(rect.origin + a * rect.u + b * rect.v)
        offset = k * (cells + 1) ** 2
        faces += [quads[:, [0, 1, 2]] + offset, quads[:, [0, 2, 3]] + offset]
    return np.vstack(vertices), np.vstack(faces)


def _textures(count: int, size: int, seed: int) -> list[np.ndarray]:
    """Band-limited random textures (several octaves of smoothed noise) in [0.1, 0.9]."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        tex = np.zeros((size, size), np.float32)
        for octave, weight in ((4, 1.0), (16, 0.6), (64, 0.35), (size // 2, 0.25)):
            noise = rng.random((octave, octave)).astype(np.float32)
            tex += weight * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
        tex -= tex.min()
        out.append(0.1 + 0.8 * tex / max(tex.max(), 1e-6))
    return out


#: The scene's texture colours, one RGB row per texture (0..1).
TINTS = np.array([[0.55, 0.75, 0.9], [0.5, 0.85, 0.8], [0.8, 0.7, 0.5], [0.7, 0.6, 0.5],
                  [0.6, 0.7, 0.6], [0.75, 0.65, 0.55], [0.65, 0.6, 0.7], [0.9, 0.6, 0.4]])


@dataclass(frozen=True)
class Marker:
    """An ArUco marker of ``dictionary`` (an OpenCV name), its black square ``size`` metres
    wide with a white margin: hung on the scene's wall centred at ``(x, z)`` = ``(x, at)``,
    or laid on its floor centred at ``(x, y)`` = ``(x, at)``, its top towards +y."""

    marker_id: int
    x: float
    at: float
    size: float
    on: str = "wall"
    dictionary: str = "DICT_4X4_50"

    def _place(self, a: float, b: float) -> np.ndarray:
        """The point ``a`` along the marker's right and ``b`` along its up from its centre."""
        if self.on == "wall":
            return np.array([self.x + a, WALL_Y - MARKER_OFFSET, self.at + b])
        return np.array([self.x + a, self.at + b, MARKER_OFFSET])

    def corners(self) -> np.ndarray:
        """The black square's corners in the world, in OpenCV's order (top-left, top-right,
        bottom-right, bottom-left as seen facing the marker)."""
        h = self.size / 2
        return np.array([self._place(-h, h), self._place(h, h), self._place(h, -h),
                         self._place(-h, -h)])

    def centre(self) -> np.ndarray:
        return self._place(0.0, 0.0)


#: The wall's plane (y), and how far in front of it markers hang.
WALL_Y, MARKER_OFFSET = 3.0, 0.002
#: A marker's white margin, as a fraction of its black square's side, on each side.
MARKER_MARGIN = 0.25


def _marker_rect_and_texture(marker: Marker, texture: int, size: int = 512
                             ) -> tuple[Rect, np.ndarray]:
    side = marker.size * (1 + 2 * MARKER_MARGIN)
    inner = int(round(size / (1 + 2 * MARKER_MARGIN)))
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, marker.dictionary))
    code = cv2.aruco.generateImageMarker(dictionary, marker.marker_id, inner)
    tex = np.full((size, size), 0.95, np.float32)
    at = (size - inner) // 2
    tex[at:at + inner, at:at + inner] = np.where(code > 127, 0.95, 0.05)
    origin = marker._place(-side / 2, -side / 2)
    up = marker._place(-side / 2, side / 2) - origin
    # the texture's rows run up the marker (v): its first row is the marker's bottom
    return Rect(origin, np.array([side, 0.0, 0.0]), up, texture), \
        np.ascontiguousarray(tex[::-1])


@dataclass
class View:
    K: np.ndarray   # 3x3, COLMAP convention (pixel centres at +0.5)
    R: np.ndarray   # world -> camera
    t: np.ndarray
    image: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 z-depth of each pixel centre, 0 for background


def look_at(centre: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``R, t`` of a camera at ``centre`` looking at ``target`` (z up)."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


def render(rects: list[Rect], textures: list[np.ndarray], K: np.ndarray, R: np.ndarray,
           t: np.ndarray, width: int, height: int, supersample: int = 2,
           tints: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast ``rects``: an RGB uint8 image and the z-depth at pixel centres. ``tints``
    (one RGB row per texture, 0..1) colour the textures; the background is black."""
    def cast(xs, ys):
        centre = -R.T @ t
        rays_cam = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1],
                             np.ones_like(xs)], -1)
        rays = rays_cam @ R  # camera -> world directions (R^T d)
        best_t = np.full(xs.shape, np.inf)
        value = np.zeros(xs.shape, np.float32)
        tint = np.zeros(xs.shape, np.int32)
        for rect in rects:
            n = rect.normal
            denom = rays @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = ((rect.origin - centre) @ n) / denom
            p = centre + tt[..., None] * rays
            rel = p - rect.origin
            a = rel @ rect.u / (rect.u @ rect.u)
            b = rel @ rect.v / (rect.v @ rect.v)
            hit = (tt > 1e-6) & (tt < best_t) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
            tex = textures[rect.texture]
            size = tex.shape[0] - 1
            sample = cv2.remap(tex, (a * size).astype(np.float32), (b * size).astype(np.float32),
                               cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            best_t = np.where(hit, tt, best_t)
            value = np.where(hit, sample, value)
            tint = np.where(hit, rect.texture, tint)
        z = np.where(np.isfinite(best_t), best_t * rays_cam[..., 2], 0)
        return value, tint, z

    s = supersample
    ys, xs = np.mgrid[0:height * s, 0:width * s].astype(np.float64)
    value, tint, _ = cast((xs + 0.5) / s, (ys + 0.5) / s)
    gray = value.reshape(height, s, width, s).mean((1, 3))
    if tints is None:
        tints = TINTS
    colour = tints[tint].reshape(height, s, width, s, 3).mean((1, 3))
    image = np.clip(gray[..., None] * colour * 255 + 0.5, 0, 255).astype(np.uint8)
    yc, xc = np.mgrid[0:height, 0:width].astype(np.float64)
    _, _, depth = cast(xc + 0.5, yc + 0.5)
    return image, depth.astype(np.float32)


def _quaternion(R: np.ndarray) -> np.ndarray:
    """``(w, x, y, z)`` of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def make_scene(folder: str | Path, *, width: int = 640, height: int = 480, views: int = 6,
               points: int = 3000, seed: int = 0, angles: list[float] | None = None,
               markers: tuple[Marker, ...] = (),
               poses: list[tuple[np.ndarray, np.ndarray]] | None = None
               ) -> tuple[Path, Path, list[View]]:
    """Render the scene into ``folder/images`` and write its sparse model to ``folder/sparse``.

    The cameras stand on an arc around the scene, ``views`` of them evenly from -35 to +35
    degrees, or at ``angles`` (degrees) when given, or at ``poses`` (each a centre and the
    point it looks at); ``markers`` hang on the wall or lie on the floor. Returns the images
    folder, the model folder and the views (with true depth maps).
    """
    folder = Path(folder)
    images_dir, model_dir = folder / "images", folder / "sparse"
    images_dir.mkdir(parents=True, exist_ok=True)
    model_dir.mkdir(parents=True, exist_ok=True)
    rects = scene_rects()
    textures = _textures(8, 512, seed)
    tints = TINTS
    for marker in markers:
        rect, texture = _marker_rect_and_texture(marker, len(textures))
        rects.append(rect)
        textures.append(texture)
        tints = np.vstack([tints, [1.0, 1.0, 1.0]])
    f = 0.9 * width
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    target = np.array([0.0, 1.6, 0.5])
    out: list[View] = []
    if angles is None:
        angles = [-35 + 70 * i / max(views - 1, 1) for i in range(views)]
    if poses is None:
        poses = [(np.array([3.6 * np.sin(a), 1.6 - 3.6 * np.cos(a), 1.9]), target)
                 for a in np.radians(angles)]
    for i, (centre, looks_at) in enumerate(poses):
        R, t = look_at(np.asarray(centre, float), np.asarray(looks_at, float))
        image, depth = render(rects, textures, K, R, t, width, height, tints=tints)
        write_image(images_dir / f"view{i:02d}.png", image)
        out.append(View(K=K, R=R, t=t, image=image, depth=depth))

    # Sparse points: surface points seen (unoccluded) by at least two views.
    rng = np.random.default_rng(seed + 1)
    observations: list[list[tuple[float, float, int]]] = [[] for _ in out]
    points3d: list[tuple[np.ndarray, list[tuple[int, int]]]] = []
    for _ in range(points * 4):
        if len(points3d) >= points:
            break
        v = out[int(rng.integers(len(out)))]
        y, x = int(rng.integers(height)), int(rng.integers(width))
        if v.depth[y, x] <= 0:
            continue
        ray = np.linalg.inv(v.K) @ [x + 0.5, y + 0.5, 1.0]
        X = v.R.T @ (ray * v.depth[y, x] - v.t)
        track = []
        for j, w in enumerate(out):
            pc = w.R @ X + w.t
            if pc[2] <= 0:
                continue
            uv = (w.K @ pc)[:2] / pc[2]
            col, row = int(uv[0]), int(uv[1])
            if 0 <= col < width and 0 <= row < height and abs(w.depth[row, col] - pc[2]) < 0.01:
                track.append((j, len(observations[j])))
                observations[j].append((uv[0], uv[1], len(points3d) + 1))
        if len(track) >= 2:
            points3d.append((X, track))
        else:  # keep only observations of accepted points
            for j, _ in track:
                observations[j].pop()
    _write_model(folder / "sparse_text", model_dir, out, observations, points3d, width, height)
    return images_dir, model_dir, out


def _write_model(text: Path, model_dir: Path, views: list[View],
                 observations: list[list[tuple[float, float, int]]],
                 points3d: list[tuple[np.ndarray, list[tuple[int, int]]]], width: int,
                 height: int) -> None:
    """The views and points as a COLMAP text model in ``text``, then binary in ``model_dir``."""
    f = views[0].K[0, 0]
    text.mkdir(exist_ok=True)
    (text / "cameras.txt").write_text(f"1 PINHOLE {width} {height} {f} {f} {width / 2} "
                                      f"{height / 2}\n")
    lines = []
    for i, v in enumerate(views):
        q = _quaternion(v.R)
        lines.append(f"{i + 1} {q[0]} {q[1]} {q[2]} {q[3]} {v.t[0]} {v.t[1]} {v.t[2]} 1 "
                     f"view{i:02d}.png")
        lines.append(" ".join(f"{x} {y} {pid}" for x, y, pid in observations[i]))
    (text / "images.txt").write_text("\n".join(lines) + "\n")
    (text / "points3D.txt").write_text("".join(
        f"{k + 1} {X[0]} {X[1]} {X[2]} 128 128 128 0 "
        + " ".join(f"{j + 1} {idx}" for j, idx in track) + "\n"
        for k, (X, track) in enumerate(points3d)))
    rec = pycolmap.Reconstruction(str(text))
    rec.write(str(model_dir))


def two_unrelated_scenes(folder: str | Path, views: int = 5) -> Path:
    """``views`` views of one scene and ``views`` of another with other textures (nothing in
    common), in one folder ``folder/images`` as ``a0...`` and ``b0...``; returns that folder."""
    folder = Path(folder)
    images = folder / "images"
    images.mkdir(parents=True)
    for prefix, seed in (("a", 1), ("b", 2)):
        scene, _, _ = make_scene(folder / prefix, width=640, height=480, views=views,
                                 seed=seed)
        for k, src in enumerate(sorted(scene.iterdir())):
            src.rename(images / f"{prefix}{k}{src.suffix}")
    return images


def _box(origin: np.ndarray, size: np.ndarray) -> list[tuple[np.ndarray, np.ndarray,
                                                               np.ndarray, np.ndarray]]:
    """The five faces of a box standing on its base: ``(origin, u, v, outward normal)``."""
    ex, ey, ez = (np.eye(3) * size)
    centre = origin + size / 2
    faces = [(origin + ez, ex, ey), (origin, ex, ez), (origin, ez, ey), (origin + ex, ey, ez),
             (origin + ey, ez, ex)]
    out = []
    for o, u, v in faces:
        n = np.cross(u, v)
        n = n / np.linalg.norm(n)
        out.append((o, u, v, n if (o + (u + v) / 2 - centre) @ n > 0 else -n))
    return out


def make_ring(folder: str | Path, *, views: int = 48, width: int = 640, height: int = 480,
              contrast: float = 0.04, seed: int = 0) -> Path:
    """A matte, nearly textureless object on black, seen by ``views`` cameras on a full ring:
    two stacked boxes, shaded by one distant light, their albedo varying by only ``contrast``
    (a fraction of its mean) so that SIFT at COLMAP's fixed threshold finds little but edges.
    Renders ``folder/images/view00.png`` on; returns the images folder."""
    folder = Path(folder)
    images_dir = folder / "images"
    images_dir.mkdir(parents=True, exist_ok=True)
    faces = _box(np.array([-0.4, -0.4, 0.0]), np.array([0.8, 0.8, 0.8])) + \
        _box(np.array([-0.25, -0.1, 0.8]), np.array([0.4, 0.35, 0.3]))
    light = np.array([0.45, -0.35, 0.82])
    light /= np.linalg.norm(light)
    rects, textures = [], []
    rng = np.random.default_rng(seed)
    for k, (o, u, v, n) in enumerate(faces):
        # fine grain only (a few pixels across on the faces), in [-1, 1]
        grain = cv2.GaussianBlur(rng.normal(size=(128, 128)).astype(np.float32), (0, 0), 1.0)
        grain = np.clip(grain / (3 * grain.std()), -1, 1)
        shade = 0.3 + 0.65 * max(float(n @ light), 0.0)
        textures.append((shade * (1 + contrast * grain)).astype(np.float32))
        rects.append(Rect(o, u, v, k))
    tints = np.full((len(faces), 3), 0.92)
    f = 0.9 * width
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    target = np.array([0.0, 0.0, 0.5])
    for i in range(views):
        angle = 2 * np.pi * i / views
        centre = np.array([2.2 * np.cos(angle), 2.2 * np.sin(angle), 1.5])
        R, t = look_at(centre, target)
        image, _ = render(rects, textures, K, R, t, width, height, tints=tints)
        write_image(images_dir / f"view{i:02d}.png", image)
    return images_dir


def surface_samples(views: list[View], step: int = 2) -> np.ndarray:
    """True surface points: every ``step``-th pixel of every view, back-projected, ``(N, 3)``."""
    out = []
    for v in views:
        h, w = v.depth.shape
        ys, xs = np.mgrid[0:h:step, 0:w:step]
        z = v.depth[ys, xs]
        keep = z > 0
        rays = np.linalg.inv(v.K) @ np.stack([xs[keep] + 0.5, ys[keep] + 0.5,
                                             np.ones(keep.sum())])
        out.append((v.R.T @ (rays * z[keep] - v.t[:, None])).T)
    return np.concatenate(out)


def cloud_scores(points: np.ndarray, truth: np.ndarray, threshold: float) -> dict:
    """ETH3D-style accuracy, completeness and F1 of ``points`` against ``truth`` at a
    distance ``threshold`` (both ``(N, 3)``)."""
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return {"accuracy": 0.0, "completeness": 0.0, "f1": 0.0, "points": 0}
    accuracy = float((cKDTree(truth).query(points)[0] <= threshold).mean())
    completeness = float((cKDTree(points).query(truth)[0] <= threshold).mean())
    f1 = 2 * accuracy * completeness / max(accuracy + completeness, 1e-12)
    return {"accuracy": round(accuracy, 4), "completeness": round(completeness, 4),
            "f1": round(f1, 4), "points": int(len(points))}


def synthetic_sequence(database: str | Path, views: int, *, points: int = 500,
                       noise_px: float = 0.5, seed: int = 0):
    """A database of ``views`` images matched in a chain (each with the next), with known
    cameras and no pixels (pycolmap's ``synthesize_dataset``; keypoints moved by
    ``noise_px`` pixels of Gaussian noise): enough for the mapping stages at survey scale.
    Returns the true reconstruction."""
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs = 1
    options.num_cameras_per_rig = 1
    options.num_frames_per_rig = views
    options.num_points3D = points
    options.match_config = pycolmap.SyntheticDatasetMatchConfig.CHAINED
    pycolmap.set_random_seed(seed)
    with pycolmap.Database.open(str(database)) as db:
        truth = pycolmap.synthesize_dataset(options, db)
        if noise_px > 0:
            noise = pycolmap.SyntheticNoiseOptions()
            noise.point2D_stddev = noise_px
            pycolmap.synthesize_noise(noise, truth, db)
    return truth


def weaken_links(database: str | Path, truth, pairs: list[tuple[str, str]], keep: int,
                 *, tracked: bool = True, seed: int = 0) -> None:
    """Keep ``keep`` matches in each image pair ``(name_a, name_b)`` of ``database``: a weak
    stretch of a survey, where COLMAP's mapper (30 inliers to register an image) splits.

    ``tracked``: the matches of the same ``keep`` 3D points of ``truth``
    (:func:`synthetic_sequence`'s reconstruction) in every pair, so a few features are tracked
    through the stretch; otherwise each pair keeps its own random ``keep``, and no track runs
    through it (two-view tracks only: the scale across it is not measured).
    """
    rng = np.random.default_rng(seed)
    chosen = set(rng.choice(sorted(truth.points3D), keep, replace=False).tolist())
    by_name = {im.name: im for im in truth.images.values()}
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        for name_a, name_b in pairs:
            a, b = ids[name_a], ids[name_b]
            geometry = db.read_two_view_geometry(a, b)
            inliers = geometry.inlier_matches
            if tracked:
                observed = by_name[name_a].points2D
                kept = [observed[int(i)].point3D_id in chosen for i in inliers[:, 0]]
            else:
                kept = np.sort(rng.choice(len(inliers), keep, replace=False))
            geometry.inlier_matches = inliers[kept]
            db.delete_matches(a, b)
            db.write_matches(a, b, geometry.inlier_matches)
            db.delete_two_view_geometry(a, b)
            db.write_two_view_geometry(a, b, geometry)


def weak_stretch_sequence(database: str | Path, views: int, keep: int, *,
                          tracked: bool = True):
    """:func:`synthetic_sequence` (0.5 px of noise) whose middle four links keep only
    ``keep`` matches (:func:`weaken_links`): a survey COLMAP's mapper splits in the middle.
    Returns the true reconstruction and the image names in capture order."""
    truth = synthetic_sequence(database, views, noise_px=0.5, seed=1)
    names = sorted(im.name for im in truth.images.values())
    middle = views // 2
    weaken_links(database, truth, [(names[k], names[k + 1])
                                   for k in range(middle - 2, middle + 2)], keep,
                 tracked=tracked)
    return truth, names


def turning_clip(source: np.ndarray, folder: str | Path, *, frames: int = 12,
                 width: int = 640, height: int = 480, focal: float = 450.0,
                 yaw_deg: float = 16.0, seed: int = 0) -> Path:
    """A camera turning on the spot over the photo ``source`` ((H, W, 3) uint8): frame ``k``
    is the photo seen through a rotation (yaw across ``yaw_deg``, a little pitch) by a
    ``focal`` pixel camera, with sensor noise; ``turn_KK.jpg`` in ``folder`` (made)."""
    def k(f: float, w: int, h: int) -> np.ndarray:
        return np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])

    k_source = k(0.8 * focal * source.shape[1] / width, source.shape[1], source.shape[0])
    rng = np.random.default_rng(seed)
    out = Path(folder)
    out.mkdir(parents=True)
    for i in range(frames):
        yaw = -yaw_deg / 2 + yaw_deg * i / max(frames - 1, 1)
        turn = cv2.Rodrigues(np.radians([2 * np.sin(i / 2), yaw, 0]))[0]
        view = cv2.warpPerspective(source, k(focal, width, height) @ turn @
                                   np.linalg.inv(k_source), (width, height))
        write_image(out / f"turn_{i:02d}.jpg",
                    np.clip(view + rng.normal(0, 2, view.shape), 0, 255).astype(np.uint8))
    return out


def still_clip(source: np.ndarray, folder: str | Path, *, frames: int = 10,
               width: int = 640, height: int = 480, seed: int = 1) -> Path:
    """One view again and again: ``source`` at ``width`` x ``height``, each copy with its own
    sensor noise; ``still_KK.jpg`` in ``folder`` (made)."""
    view = cv2.resize(source, (width, height), interpolation=cv2.INTER_AREA)
    rng = np.random.default_rng(seed)
    out = Path(folder)
    out.mkdir(parents=True)
    for i in range(frames):
        write_image(out / f"still_{i:02d}.jpg",
                    np.clip(view + rng.normal(0, 3, view.shape), 0, 255).astype(np.uint8))
    return out


def moving_clip(source: np.ndarray, folder: str | Path, *, frames: int = 30,
                width: int = 640, height: int = 480, seed: int = 2) -> Path:
    """Open water with something swimming through it: a still camera over blue water (a
    gradient with faint haze), an animal textured from the photo ``source`` ((H, W, 3) uint8)
    crossing the view while its body undulates, and drifting particles; each frame with its
    own sensor noise. Consecutive frames match on the animal, which moves and bends, so no
    camera motion explains them; ``swim_KK.jpg`` in ``folder`` (made)."""
    rng = np.random.default_rng(seed)
    rows = np.linspace(0.0, 1.0, height)[:, None, None]
    water = (np.array([40.0, 120.0, 170.0]) * (1 - rows) + np.array([15.0, 60.0, 90.0]) * rows)
    haze = cv2.GaussianBlur(rng.normal(0, 40, (height, width)), (0, 0), width / 20)[..., None]
    water = np.broadcast_to(water, (height, width, 3)) + haze
    body_w, body_h = width * 2 // 5, height // 4
    skin = cv2.resize(source, (body_w, body_h), interpolation=cv2.INTER_AREA).astype(float)
    yy, xx = np.mgrid[0:body_h, 0:body_w]
    shape = ((xx - body_w / 2) / (body_w / 2)) ** 2 + ((yy - body_h / 2) / (body_h / 2)) ** 2
    alpha = np.clip((1 - shape) * 6, 0, 1)[..., None]
    particles = np.column_stack([rng.uniform(0, width, 200), rng.uniform(0, height, 200)])
    drift = np.column_stack([rng.normal(0.5, 2, 200), rng.normal(3, 1.5, 200)])
    radii = rng.uniform(1, 2.5, 200).round().astype(int)
    out = Path(folder)
    out.mkdir(parents=True)
    for i in range(frames):
        t = i / max(frames - 1, 1)
        # the body bends along its whole length: two waves run from head to tail, a cycle
        # every 5 frames, so no one rigid motion carries a frame's matches onto the next's
        wave = 0.1 * body_h * np.sin(2 * np.pi * (2 * xx / body_w - i / 5))
        bent = cv2.remap(skin, xx.astype(np.float32), (yy + wave).astype(np.float32),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        x0 = int((0.05 + 0.5 * t) * width)
        y0 = int(height / 3 + 0.05 * height * np.sin(2 * np.pi * t))
        view = water.copy()
        patch = view[y0:y0 + body_h, x0:x0 + body_w]
        patch[:] = alpha * bent + (1 - alpha) * patch
        for (px, py), r in zip((particles + i * drift) % [width, height], radii):
            cv2.circle(view, (int(px), int(py)), int(r), (220, 230, 230), -1)
        write_image(out / f"swim_{i:02d}.jpg",
                    np.clip(view + rng.normal(0, 2, view.shape), 0, 255).astype(np.uint8))
    return out
