"""``occ-mocap prop-background OUT BAG --props FILE --out DIR``: background models that show the
props, learned from the capture frames of a tracked run.

Why
---
A chair that was brought in after the background was taken (the Utrecht recording's, a studio's
stool) is foreground in every capture frame. The props (:mod:`occ_fusion.props`) take its voxels
out and what it hid, but not the hull it makes with the person in front of it: there a camera
that sees the chair says "occupied" whether the person is in front of it or not. The capture
frames do show the chair wherever the person is not in front of it; a tracked run says where
the person is. So a second pass can take the chair into the background, and the fusion then
treats it as a background taken with the chair in place.

How
---
1. Per camera, the props' pixels: those whose viewing ray crosses a prop box.
2. Per capture frame with a pose in ``OUT`` (``keypoints.csv``), the body's pixels: the
   skeleton's bones drawn as capsules (:data:`BODY_CAPSULES`, metres, plus ``--margin``),
   projected through the camera model. A frame without a pose covers every pixel.
3. A prop pixel free of the body in at least ``--min-frames`` frames is learned: the per-channel
   median of those frames. The others keep the empty room's background (the person always
   covers them: they stay foreground, as before).
4. The bag's background frames (the first ``--background-frames``, as the fusion node learns
   them) with the learned pixels put in become a :class:`~occ_fusion.background.BackgroundModel`
   per camera: ``DIR/<camera>.npz``, the fusion node's ``background_file: DIR``.

The second pass is then ``occ-mocap run BAG --props FILE --background-file DIR`` (or those
two parameters of the fusion node in a params file). Measured on synthetic seated sequences
(README, "A seated person with ground truth"). The radii and the margin were set once from body
proportions, not tuned.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

from occ_fusion.background import DEFAULT_SIGMA_FLOOR, BackgroundModel, check_sigma_floor
from occ_fusion.props import Props
from occ_msgs_py.camera import CameraModel
from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.runio import BagFrames, run_keypoints

#: The body as capsules between keypoints (a keypoint twice: a sphere), radius in m.
BODY_CAPSULES = (
    ('pelvis', 'neck', 0.17), ('neck', 'head', 0.13), ('head', 'head', 0.14),
    ('l_hip', 'r_hip', 0.10), ('l_shoulder', 'r_shoulder', 0.08),
    ('l_hip', 'l_knee', 0.09), ('r_hip', 'r_knee', 0.09),
    ('l_knee', 'l_ankle', 0.07), ('r_knee', 'r_ankle', 0.07),
    ('l_ankle', 'l_ankle', 0.10), ('r_ankle', 'r_ankle', 0.10),
    ('l_shoulder', 'l_elbow', 0.06), ('r_shoulder', 'r_elbow', 0.06),
    ('l_elbow', 'l_wrist', 0.05), ('r_elbow', 'r_wrist', 0.05),
    ('l_wrist', 'l_wrist', 0.08), ('r_wrist', 'r_wrist', 0.08))
DEFAULT_MARGIN = 0.04
DEFAULT_MIN_FRAMES = 3
DEFAULT_BACKGROUND_FRAMES = 20
_SAMPLES = 12
_FAR = 100.0   # m: a ray's end, beyond any prop


def pixel_rays(camera: CameraModel) -> np.ndarray:
    """Unit world-frame viewing ray of every pixel centre, shape (H, W, 3), lens distortion
    undone (``cv2.undistortPoints``)."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(pix, camera.K, camera.dist).reshape(-1, 2)
    d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ camera.world2cam_R
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d.reshape(camera.height, camera.width, 3)


def prop_pixels(camera: CameraModel, props: Props) -> np.ndarray:
    """Pixels whose viewing ray crosses a prop, (H, W) bool."""
    origin = camera.center_in_world
    rays = pixel_rays(camera).reshape(-1, 3)
    return props.hidden(origin, origin + _FAR * rays).reshape(camera.height, camera.width)


def body_pixels(camera: CameraModel, keypoints, margin: float = DEFAULT_MARGIN) -> np.ndarray:
    """Pixels the body covers, (H, W) bool: :data:`BODY_CAPSULES` grown by ``margin`` (m),
    drawn as discs along each bone; every pixel when a keypoint is missing."""
    kp = np.asarray(keypoints, dtype=np.float64).reshape(len(KEYPOINT_NAMES), 3)
    out = np.zeros((camera.height, camera.width), np.uint8)
    if not np.all(np.isfinite(kp)):
        out[:] = 1
        return out.astype(bool)
    ix = KEYPOINT_NAMES.index
    t = np.linspace(0.0, 1.0, _SAMPLES)[:, None]
    f = float(max(camera.K[0, 0], camera.K[1, 1]))
    for a, b, radius in BODY_CAPSULES:
        pts = kp[ix(a)] + t * (kp[ix(b)] - kp[ix(a)])
        px, depth = camera.project(pts)
        for (u, v), d in zip(px, depth, strict=True):
            if np.isfinite(u) and np.isfinite(v) and d > 0:
                r = int(np.ceil(f * (radius + margin) / d))
                cv2.circle(out, (int(round(u)), int(round(v))), r, 1, -1)
    return out.astype(bool)


class PropLearner:
    """Accumulates one camera's prop pixels over the capture frames (module docstring)."""

    def __init__(self, camera: CameraModel, props: Props, margin: float = DEFAULT_MARGIN):
        self.camera = camera
        self.margin = float(margin)
        self.mask = prop_pixels(camera, props)
        self._rows, self._cols = np.nonzero(self.mask)
        self._values: list[np.ndarray] = []
        self._free: list[np.ndarray] = []

    def add(self, rgb: np.ndarray, keypoints) -> None:
        """One capture frame (RGB, the camera's size) and its pose (15 x 3, NaN: none)."""
        if rgb.shape[:2] != (self.camera.height, self.camera.width):
            raise ValueError(f'{self.camera.name}: image {rgb.shape[1]}x{rgb.shape[0]}, the '
                             f'camera is {self.camera.width}x{self.camera.height}')
        body = body_pixels(self.camera, keypoints, self.margin)
        self._values.append(np.asarray(rgb)[self._rows, self._cols])
        self._free.append(~body[self._rows, self._cols])

    def learned(self, min_frames: int = DEFAULT_MIN_FRAMES):
        """``(rows, cols, rgb (n, 3) uint8)`` of the prop pixels free in ``min_frames`` frames
        at least: their per-channel median over those frames."""
        if not self._values or self._rows.size == 0:
            empty = np.empty(0, dtype=np.int64)
            return empty, empty, np.empty((0, 3), np.uint8)
        free = np.stack(self._free)
        ok = free.sum(axis=0) >= min_frames
        values = np.stack(self._values)[:, ok].astype(np.float32)
        values[~free[:, ok]] = np.nan
        median = np.nanmedian(values, axis=0) if ok.any() else np.empty((0, 3))
        return (self._rows[ok], self._cols[ok],
                np.clip(np.rint(median), 0, 255).astype(np.uint8))

    def model(self, background_frames, min_frames: int = DEFAULT_MIN_FRAMES,
              sigma_floor=DEFAULT_SIGMA_FLOOR, learned=None) -> BackgroundModel:
        """The background model of ``background_frames`` (RGB, the empty room) with the
        learned prop pixels (``learned``: :meth:`learned`'s result, computed here when None) put
        into every frame."""
        rows, cols, rgb = self.learned(min_frames) if learned is None else learned
        frames = []
        for bg in background_frames:
            bg = np.array(bg, copy=True)
            bg[rows, cols] = rgb
            frames.append(bg)
        return BackgroundModel.from_frames(frames, sigma_floor)


def prop_background(out_dir, bag_dir, props_path, dest, margin: float = DEFAULT_MARGIN,
                    min_frames: int = DEFAULT_MIN_FRAMES,
                    background_frames: int = DEFAULT_BACKGROUND_FRAMES, force: bool = False,
                    log=print, sigma_floor=DEFAULT_SIGMA_FLOOR) -> list[Path]:
    """Learn every camera's model (module docstring) and write ``dest/<camera>.npz``; returns
    the files. ``dest`` is written whole or not at all (a temporary directory, renamed)."""
    if margin < 0:
        raise ValueError(f'--margin must be >= 0 (m), got {margin}')
    if min_frames < 1:
        raise ValueError(f'--min-frames must be >= 1, got {min_frames}')
    try:
        sigma_floor = check_sigma_floor(sigma_floor)
    except ValueError as exc:
        raise ValueError(f'--sigma-floor: {exc}') from None
    dest = Path(dest)
    if dest.exists() and any(dest.iterdir()) and not force:
        raise ValueError(f'{dest} exists and is not empty (--force replaces it)')
    props = Props.load(props_path)
    keypoints = run_keypoints(out_dir)
    if not keypoints:
        raise ValueError(f'{out_dir}: the run has no pose (keypoints.csv): nothing says where '
                         'the person is')
    bag = BagFrames(bag_dir)
    if not bag.has_backgrounds:
        raise ValueError(f'{bag_dir}: no background topics (/camN/background/image_raw)')
    props.check_cameras(bag.cameras)
    learners = [PropLearner(c, props, margin) for c in bag.cameras]
    missing = np.full((len(KEYPOINT_NAMES), 3), np.nan)
    n = len(bag.stamps)
    for k, (stamp, images) in enumerate(bag.frames()):
        kp = keypoints.get(stamp, missing)
        for learner, rgb in zip(learners, images, strict=True):
            learner.add(rgb, kp)
        if (k + 1) % 50 == 0 or k + 1 == n:
            log(f'prop-background: {k + 1}/{n} frames read')
    plates = bag.backgrounds(background_frames)
    tmp = dest.with_name(dest.name + '.part')
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        names = []
        for learner, frames in zip(learners, plates, strict=True):
            if not frames:
                raise ValueError(f'{bag_dir}: no background frame of {learner.camera.name}')
            learned = learner.learned(min_frames)
            learner.model(frames, sigma_floor=sigma_floor, learned=learned).save(
                tmp / f'{learner.camera.name}.npz')
            rows = learned[0]
            names.append(learner.camera.name)
            log(f'prop-background: {learner.camera.name}: {int(learner.mask.sum())} prop pixels, '
                f'{rows.size} learned from the capture frames')
        if dest.exists():
            shutil.rmtree(dest)
        os.replace(tmp, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [dest / f'{name}.npz' for name in names]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog='occ-mocap prop-background', description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('out_dir', type=Path,
                   help='an occ-mocap run output (the first pass, with the props)')
    p.add_argument('bag_dir', type=Path, help='the bag the run was made from')
    p.add_argument('--props', type=Path, required=True, metavar='FILE',
                   help="the props file (the fusion's props_file)")
    p.add_argument('--out', type=Path, required=True, metavar='DIR',
                   help="directory of <camera>.npz models (the fusion's background_file)")
    p.add_argument('--margin', type=float, default=DEFAULT_MARGIN,
                   help='m added to every body capsule (default %(default)s)')
    p.add_argument('--min-frames', type=int, default=DEFAULT_MIN_FRAMES,
                   help='frames a prop pixel must be free of the body in (default %(default)s)')
    p.add_argument('--background-frames', type=int, default=DEFAULT_BACKGROUND_FRAMES,
                   help="the bag's background frames per camera (default %(default)s, as the "
                        'fusion node)')
    p.add_argument('--sigma-floor', type=float, nargs='+', default=list(DEFAULT_SIGMA_FLOOR),
                   metavar='S', help="lower bound of the models' sigma, Y U V: the fusion "
                                     "node's background_sigma_floor (default %(default)s)")
    p.add_argument('--force', action='store_true', help='replace a non-empty --out')
    args = p.parse_args(argv)
    try:
        files = prop_background(args.out_dir, args.bag_dir, args.props, args.out,
                                margin=args.margin, min_frames=args.min_frames,
                                background_frames=args.background_frames, force=args.force,
                                log=lambda m: print(m, file=sys.stderr),
                                sigma_floor=args.sigma_floor)
    except (ValueError, FileNotFoundError) as exc:
        print(f'occ-mocap prop-background: {exc}', file=sys.stderr)
        return 2
    print(f'occ-mocap prop-background: wrote {len(files)} models in {args.out}; run again with '
          f'background_file: {args.out} and props_file: {args.props}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
