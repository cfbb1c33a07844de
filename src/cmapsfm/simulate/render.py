"""One frame, ray cast: the floor's albedo where each pixel's ray meets it, lit from above
(and by the camera's light), seen through the water, blurred by the camera's motion, with
sensor noise."""

from __future__ import annotations

import cv2
import numpy as np

from .camera import Camera
from .paths import Pose
from .seafloor import Seafloor
from .water import Water

#: sRGB level -> linear light (gamma 2.2).
_LINEAR = ((np.arange(256, dtype=np.float32) / 255) ** 2.2).astype(np.float32)


class Renderer:
    """A seafloor and its albedo, ready to render from any pose of ``camera``.

    ``albedo`` is ``(rows, cols, 3)`` uint8 sRGB over ``floor``'s extent at ``texel`` metres
    a pixel (row 0 south); it is kept as a pyramid so that a frame samples the level nearest
    its own ground resolution.
    """

    def __init__(self, floor: Seafloor, albedo: np.ndarray, texel: float, camera: Camera,
                 water: Water, depth: float, light: float) -> None:
        import open3d as o3d

        self._scene = floor.raycasting_scene()
        self._o3d = o3d
        self.floor, self.camera, self.water, self.light = floor, camera, water, light
        self.ambient = water.ambient(depth)
        self.rays = camera.pixel_rays()
        self.pyramid = [albedo]
        while min(self.pyramid[-1].shape[:2]) > 64 and len(self.pyramid) < 8:
            self.pyramid.append(cv2.pyrDown(self.pyramid[-1]))
        self.texel = texel

    def cast(self, pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(range (N,), normals (N, 3), directions (N, 3))`` of every pixel's ray in the
        world; ``inf`` range where it meets no floor."""
        directions = self.rays @ pose.R.astype(np.float32)
        origins = np.broadcast_to(pose.C.astype(np.float32), directions.shape)
        rays = self._o3d.core.Tensor(np.ascontiguousarray(
            np.concatenate([origins, directions], 1)))
        hit = self._scene.cast_rays(rays, nthreads=1)
        return hit["t_hit"].numpy(), hit["primitive_normals"].numpy(), directions

    def radiance(self, pose: Pose) -> np.ndarray:
        """Linear light reaching the camera, ``(height, width, 3)`` float32, exposed so that
        the median grey is 0.18."""
        cam = self.camera
        distance, normals, directions = self.cast(pose)
        seen = np.isfinite(distance)
        z = np.where(seen, distance, 0).astype(np.float32)
        albedo = self._sample(pose.C, directions, z, seen)
        lit = (0.3 + 0.7 * np.clip(normals[:, 2:3], 0, 1)) * self.ambient
        if self.light > 0:
            facing = np.clip(-(normals * directions).sum(1), 0, 1)
            cone = self.rays[:, 2] ** 4  # a light's beam narrower than the lens
            fall = facing * cone / np.maximum(z, 0.05) ** 2
            outbound = np.exp(-np.asarray(self.water.attenuation, np.float32) * z[:, None])
            lit = lit + self.light * fall[:, None] * outbound
        light = self.water.formation(albedo * lit, np.where(seen, distance, np.inf),
                                     self.ambient)
        grey = float(np.median(light @ np.array([0.2126, 0.7152, 0.0722], np.float32)))
        light *= np.float32(0.18 / max(grey, 1e-6))
        return light.reshape(cam.height, cam.width, 3)

    def _sample(self, centre: np.ndarray, directions: np.ndarray, z: np.ndarray,
                seen: np.ndarray) -> np.ndarray:
        """The albedo (linear, ``(N, 3)``) where each ray lands, from the pyramid level
        nearest the frame's ground resolution."""
        cam = self.camera
        gsd = float(np.median(z[seen])) / cam.fx if seen.any() else self.texel
        level = int(np.clip(np.floor(np.log2(max(gsd / self.texel, 1.0))), 0,
                            len(self.pyramid) - 1))
        size = self.texel * 2 ** level
        x = (centre[0] + z * directions[:, 0] - self.floor.x0) / size
        y = (centre[1] + z * directions[:, 1] - self.floor.y0) / size
        shape = (cam.height, cam.width)
        sample = cv2.remap(self.pyramid[level], x.reshape(shape).astype(np.float32),
                           y.reshape(shape).astype(np.float32), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT)
        return _LINEAR[sample.reshape(-1, 3)]

    def frame(self, pose: Pose, *, exposure: float, noise: float,
              rng: np.random.Generator) -> np.ndarray:
        """The frame as the camera writes it: ``(height, width, 3)`` uint8 sRGB."""
        light = self.radiance(pose)
        light = motion_blur(light, self.camera, pose, exposure)
        value = np.clip(light, 0, 1) ** (1 / 2.2)
        if noise > 0:
            sigma = noise / 255 * np.sqrt((value + 0.05) / 0.55)
            value = value + sigma * rng.standard_normal(value.shape, np.float32)
        return np.clip(value * 255 + 0.5, 0, 255).astype(np.uint8)


def motion_blur(image: np.ndarray, camera: Camera, pose: Pose, exposure: float) -> np.ndarray:
    """``image`` smeared along the floor's motion in the frame during ``exposure`` seconds
    (a line kernel: the camera looks down on a floor at about its height)."""
    if exposure <= 0:
        return image
    moving = pose.R @ pose.velocity
    height = max(float(pose.C[2]), 0.2)
    length = float(np.hypot(*moving[:2])) * exposure * camera.fx / height
    if length < 1.0:
        return image
    size = int(np.ceil(length)) | 1
    kernel = np.zeros((size, size), np.float32)
    angle = np.arctan2(moving[1], moving[0])
    half = (size - 1) / 2
    ends = [(half - np.cos(angle) * length / 2, half - np.sin(angle) * length / 2),
            (half + np.cos(angle) * length / 2, half + np.sin(angle) * length / 2)]
    cv2.line(kernel, tuple(int(round(v * 16)) for v in ends[0]),
             tuple(int(round(v * 16)) for v in ends[1]), 1.0, 1, cv2.LINE_AA, shift=4)
    return cv2.filter2D(image, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)
