"""``occ-mocap overlay OUT BAG``: the tracked skeleton drawn over the camera images.

``occ-mocap overlay OUT BAG [--camera N] [--frames START:END] [--stride N] [--voxels]
[--props FILE] [--scale F] [--video OUT.mp4 | --png DIR_OR_FILE.png]``

For every chosen capture frame of ``BAG`` (the bag ``OUT`` was made from), the images of all its
cameras are tiled into one grid (or only camera ``N``), each with the skeleton of ``OUT``
projected into it through the camera's model (lens distortion included, bones drawn as curves
of projected samples): the trunk and head white, the left limbs orange, the right limbs cyan,
keypoints as dots, the tracker's state in the corner. ``--voxels`` adds the occupied voxels of
``OUT/output.mcap`` (``/occupancy/points``) as translucent magenta dots; ``--props FILE`` the
edges of the static props the fusion was given (:mod:`occ_fusion.props`) in green, to check a
props file against the images. Frames without a pose show the images and say so.

Output: ``--video OUT.mp4`` (OpenCV's ``mp4v``, at the bag's frame rate), otherwise one PNG per
frame into ``--png DIR`` (``frame_NNNNNN.png``, default ``OUT/overlay/``) or, for one frame,
``--png FILE.png``. Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from occ_fusion.props import Props
from occ_msgs_py import topics
from occ_tools.runio import BONES, BagFrames, bone_samples, run_keypoints, run_states, run_voxels
from occ_tools.videoseq import FrameRange

#: BGR colours: trunk and head, left limbs, right limbs, voxels, props.
TRUNK, LEFT, RIGHT, VOXEL = (255, 255, 255), (0, 140, 255), (255, 220, 0), (255, 0, 255)
PROP = (60, 220, 60)
SAMPLES = 9


def _bone_colour(name: str):
    joints = name.split('-')
    if any(j.startswith('l_') for j in joints):
        return LEFT
    if any(j.startswith('r_') for j in joints):
        return RIGHT
    return TRUNK


def _curve(line) -> np.ndarray | None:
    """A projected polyline (n, 2) as cv2's fixed-point points (``shift=4``), its non-finite
    samples left out; None when fewer than two remain."""
    good = np.all(np.isfinite(line), axis=1)
    if good.sum() < 2:
        return None
    return np.rint(line[good] * 16).astype(np.int32).reshape(-1, 1, 2)


def draw_camera(rgb, camera, keypoints=None, voxels=None, label: str = '',
                prop_edges=None) -> np.ndarray:
    """One camera's image (RGB in, BGR out) with the skeleton (and voxels, and the props'
    edges: segments (n, 2, 3), :meth:`occ_fusion.props.Props.edges`) drawn on it."""
    img = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    lw = max(2, int(round(img.shape[1] / 320)))
    if prop_edges is not None and len(prop_edges):
        t = np.linspace(0.0, 1.0, SAMPLES)[None, :, None]
        e = np.asarray(prop_edges, dtype=np.float64)
        px, _ = camera.project((e[:, :1] + t * (e[:, 1:2] - e[:, :1])).reshape(-1, 3))
        for line in px.reshape(len(e), SAMPLES, 2):
            pts = _curve(line)
            if pts is not None:
                cv2.polylines(img, [pts], False, PROP, max(1, lw - 1), cv2.LINE_AA, shift=4)
    if voxels is not None and len(voxels):
        px, _ = camera.project(voxels)
        ok = camera.in_image(px)
        layer = img.copy()
        for u, v in np.rint(px[ok]).astype(int):
            cv2.circle(layer, (int(u), int(v)), lw, VOXEL, -1)
        img = cv2.addWeighted(layer, 0.35, img, 0.65, 0)
    if keypoints is not None:
        samples = bone_samples(keypoints, SAMPLES)
        px, _ = camera.project(samples)
        for (name, _a, _b), line in zip(BONES, px, strict=True):
            pts = _curve(line)
            if pts is not None:
                cv2.polylines(img, [pts], False, (0, 0, 0), lw + 2, cv2.LINE_AA, shift=4)
                cv2.polylines(img, [pts], False, _bone_colour(name), lw, cv2.LINE_AA, shift=4)
        kp_px, _ = camera.project(np.asarray(keypoints, dtype=np.float64))
        for k, (u, v) in enumerate(kp_px):
            if np.isfinite(u) and np.isfinite(v):
                colour = _bone_colour(topics.KEYPOINT_NAMES[k])
                cv2.circle(img, (int(round(u)), int(round(v))), lw + 2, colour, -1, cv2.LINE_AA)
    if label:
        cv2.putText(img, label, (6, 18 * lw), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * lw, (0, 0, 0),
                    3 * lw, cv2.LINE_AA)
        cv2.putText(img, label, (6, 18 * lw), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * lw,
                    (255, 255, 255), lw, cv2.LINE_AA)
    return img


def tile(images, scale: float = 1.0) -> np.ndarray:
    """Images (BGR, the same size) in a grid of floor(sqrt(n)) rows (8 cameras: 2 x 4), each
    resized by ``scale``."""
    n = len(images)
    rows = max(1, int(np.floor(np.sqrt(n))))
    cols = int(np.ceil(n / rows))
    h, w = images[0].shape[:2]
    th, tw = max(1, int(round(h * scale))), max(1, int(round(w * scale)))
    grid = np.zeros((rows * th, cols * tw, 3), np.uint8)
    for k, img in enumerate(images):
        if img.shape[:2] != (th, tw):
            img = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        r, c = divmod(k, cols)
        grid[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = img
    return grid


def _write_png(path: Path, img) -> None:
    tmp = path.with_name(path.stem + '.part.png')
    if not cv2.imwrite(str(tmp), img):
        raise ValueError(f'{path}: cannot write')
    os.replace(tmp, path)


def overlay(out_dir, bag_dir, camera: int | None = None, frames: FrameRange | None = None,
            stride: int = 1, voxels: bool = False, scale: float | None = None,
            video: Path | None = None, png: Path | None = None,
            props: Path | None = None) -> list[Path]:
    """Draw the run over its bag (module docstring); returns the files written."""
    if stride < 1:
        raise ValueError(f'--stride must be >= 1, got {stride}')
    out_dir = Path(out_dir)
    keypoints = run_keypoints(out_dir)
    states = run_states(out_dir)
    bag = BagFrames(bag_dir)
    cams = list(range(len(bag.cameras)))
    if camera is not None:
        if camera not in bag.indices:
            raise ValueError(f'--camera {camera}: the bag has cameras '
                             f'{", ".join(map(str, bag.indices))}')
        cams = [bag.indices.index(camera)]
    if scale is None:
        scale = 1.0 if len(cams) == 1 else 0.5
    if not 0 < scale <= 4:
        raise ValueError(f'--scale must be in (0, 4], got {scale}')
    r = frames or FrameRange()
    stop = len(bag.stamps) if r.stop is None else r.stop
    if r.start >= len(bag.stamps) or stop > len(bag.stamps):
        raise ValueError(f'--frames {r.start}:{stop}: the bag has {len(bag.stamps)} frames')
    chosen = list(range(r.start, stop, stride))
    stamps = [bag.stamps[i] for i in chosen]
    vox = run_voxels(out_dir, stamps) if voxels else {}
    edges = Props.load(props).edges() if props is not None else None
    if video is None:
        png = Path(png) if png is not None else out_dir / 'overlay'
        single = png.suffix.lower() == '.png'
        if single and len(stamps) != 1:
            raise ValueError(f'--png {png}: a file takes one frame ({len(stamps)} chosen); give a '
                             'directory')
        (png.parent if single else png).mkdir(parents=True, exist_ok=True)
    else:
        video = Path(video)
        video.parent.mkdir(parents=True, exist_ok=True)
    period = np.median(np.diff(bag.stamps)) / 1e9 if len(bag.stamps) > 1 else 1 / 25
    writer, tmp, written = None, None, []
    try:
        for i, (stamp, images) in zip(chosen, bag.frames(stamps), strict=True):
            kp = keypoints.get(stamp)
            state = states.get(stamp, 'no pose' if kp is None else '')
            tiles = [draw_camera(images[c], bag.cameras[c], kp, vox.get(stamp),
                                 f'{bag.cameras[c].name}  frame {i}  {state}'.rstrip(), edges)
                     for c in cams]
            grid = tile(tiles, scale)
            if video is not None:
                if writer is None:
                    tmp = video.with_name(video.stem + '.part' + video.suffix)
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*'mp4v'),
                                             1.0 / (period * stride), grid.shape[1::-1])
                    if not writer.isOpened():
                        raise ValueError(f'{video}: cannot write an mp4v video')
                writer.write(grid)
            else:
                path = png if single else png / f'frame_{i:06d}.png'
                _write_png(path, grid)
                written.append(path)
        if writer is not None:
            writer.release()
            writer = None
            os.replace(tmp, video)
            written.append(video)
    finally:
        if writer is not None:
            writer.release()
            tmp.unlink(missing_ok=True)
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='occ-mocap overlay',
                                description='Draw the tracked skeleton (and the occupied voxels) '
                                            'over the camera images of the bag.')
    p.add_argument('out_dir', type=Path, help='an occ-mocap run output')
    p.add_argument('bag_dir', type=Path, help='the bag the run was made from')
    p.add_argument('--camera', type=int, default=None, metavar='N', help='only camera N')
    p.add_argument('--frames', default=None, metavar='START:END',
                   help='capture frames (index in the bag, END excluded; default all)')
    p.add_argument('--frame', type=int, default=None, metavar='I', help='one frame: I:I+1')
    p.add_argument('--stride', type=int, default=1, metavar='N', help='every Nth frame')
    p.add_argument('--voxels', action='store_true', help='draw the occupied voxels too')
    p.add_argument('--props', type=Path, default=None, metavar='FILE',
                   help="draw the edges of a props file's boxes (the fusion's props_file)")
    p.add_argument('--scale', type=float, default=None,
                   help='size of each tile (default 0.5 for a grid, 1 for one camera)')
    out = p.add_mutually_exclusive_group()
    out.add_argument('--video', type=Path, default=None, metavar='OUT.mp4',
                     help='write an MP4 video of the chosen frames')
    out.add_argument('--png', type=Path, default=None, metavar='DIR|FILE.png',
                     help='PNG per frame into DIR (default OUT/overlay/), or FILE.png for one')
    args = p.parse_args(argv)
    try:
        if args.frame is not None and args.frames is not None:
            raise ValueError('give --frame or --frames, not both')
        frames = (FrameRange(args.frame, args.frame + 1) if args.frame is not None
                  else FrameRange.parse(args.frames) if args.frames else None)
        written = overlay(args.out_dir, args.bag_dir, camera=args.camera, frames=frames,
                          stride=args.stride, voxels=args.voxels, scale=args.scale,
                          video=args.video, png=args.png, props=args.props)
    except (ValueError, FileNotFoundError) as exc:
        print(f'occ-mocap overlay: {exc}', file=sys.stderr)
        return 2
    where = written[0] if len(written) == 1 else f'{len(written)} files in {written[0].parent}'
    print(f'occ-mocap overlay: wrote {where}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
