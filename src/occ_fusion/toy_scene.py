"""A tiny ray-cast scene (spheres in front of a textured background) for tests and examples.

Not a substitute for the synthetic sequences of :mod:`occ_tools.synth`: it exists so the fusion
can be checked against exact silhouettes in milliseconds, with no other module involved.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from occ_msgs_py.camera import intrinsics, look_at


@dataclasses.dataclass
class ToyScene:
    """Cameras on a ring looking at spheres; render backgrounds, frames and true silhouettes.

    Parameters
    ----------
    cameras : list of CameraModel
    spheres : list of (center (3,), radius) in m
    backgrounds : list of ndarray, shape (H, W, 3), uint8
        The noise-free empty scene per camera.
    """

    cameras: list
    spheres: list
    backgrounds: list

    def silhouettes(self) -> list[np.ndarray]:
        """True silhouettes, (H, W) bool per camera: the pixel's viewing ray meets a sphere."""
        out = []
        for cam in self.cameras:
            rows, cols = np.mgrid[0:cam.height, 0:cam.width]
            pix = np.stack([cols.ravel(), rows.ravel(), np.ones(rows.size)], axis=1)
            rays = pix @ np.linalg.inv(cam.K).T @ cam.world2cam_R  # world directions
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            origin = cam.center_in_world
            hit = np.zeros(rows.size, dtype=bool)
            for center, radius in self.spheres:
                oc = origin - np.asarray(center)
                b = rays @ oc
                c = oc @ oc - radius * radius
                disc = b * b - c
                hit |= (disc >= 0) & (-b + np.sqrt(np.maximum(disc, 0)) > 0)
            out.append(hit.reshape(cam.height, cam.width))
        return out

    def contains(self, points_in_world) -> np.ndarray:
        """Inside any sphere, shape (n,) bool."""
        p = np.asarray(points_in_world, dtype=np.float64)
        inside = np.zeros(len(p), dtype=bool)
        for center, radius in self.spheres:
            inside |= np.sum((p - np.asarray(center)) ** 2, axis=1) <= radius * radius
        return inside

    def render(self, rng, noise: float = 3.0, foreground_rgb=(200, 40, 40)) -> list[np.ndarray]:
        """A frame per camera: background + Gaussian noise, spheres painted a flat colour."""
        frames = []
        for bg, sil in zip(self.backgrounds, self.silhouettes(), strict=True):
            img = bg.astype(np.float64) + rng.normal(0.0, noise, bg.shape)
            img[sil] = np.asarray(foreground_rgb, dtype=np.float64) + rng.normal(
                0.0, noise, (int(sil.sum()), 3))
            frames.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
        return frames

    def background_frames(self, rng, n: int = 10, noise: float = 3.0) -> list[list[np.ndarray]]:
        """``n`` noisy empty-scene frames per camera."""
        return [[np.clip(np.round(bg + rng.normal(0.0, noise, bg.shape)), 0, 255)
                 .astype(np.uint8) for _ in range(n)] for bg in self.backgrounds]


def make_toy_scene(rng, num_cameras: int = 4, width: int = 80, height: int = 60,
                   spheres=(((0.0, 0.0, 1.0), 0.3),), radius: float = 3.0,
                   height_of_cameras: float = 1.5) -> ToyScene:
    """Cameras evenly spaced on a horizontal ring of ``radius`` (m) looking at (0, 0, 1).

    The background is a smooth random colour field (so each pixel has its own mean).
    """
    K = intrinsics(1.2 * width, 1.2 * width, (width - 1) / 2, (height - 1) / 2)
    cameras = []
    for i in range(num_cameras):
        a = 2 * np.pi * i / num_cameras + 0.3
        center = (radius * np.cos(a), radius * np.sin(a), height_of_cameras)
        cameras.append(look_at(center, (0.0, 0.0, 1.0), K, width, height, name=f'cam{i}'))
    backgrounds = []
    for _ in cameras:
        coarse = rng.uniform(40, 160, (height // 10 + 2, width // 10 + 2, 3))
        yy = np.linspace(0, coarse.shape[0] - 1.001, height)
        xx = np.linspace(0, coarse.shape[1] - 1.001, width)
        y0, x0 = np.floor(yy).astype(int), np.floor(xx).astype(int)
        fy, fx = (yy - y0)[:, None, None], (xx - x0)[None, :, None]
        img = ((1 - fy) * (1 - fx) * coarse[y0][:, x0] + (1 - fy) * fx * coarse[y0][:, x0 + 1]
               + fy * (1 - fx) * coarse[y0 + 1][:, x0] + fy * fx * coarse[y0 + 1][:, x0 + 1])
        backgrounds.append(np.round(img).astype(np.uint8))
    return ToyScene(cameras=cameras, spheres=[(np.asarray(c, float), float(r)) for c, r in spheres],
                    backgrounds=backgrounds)
