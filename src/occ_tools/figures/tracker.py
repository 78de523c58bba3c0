"""README figure: automatic initialisation on the real GrImage dancer frame.

``python -m occ_tools.figures.tracker [--data DIR] [--out docs/tracker_dancer.png]`` fuses the
eight real silhouettes (``OccupancyFusion.fuse_silhouettes``) on a 2 cm grid, initialises the
tracker automatically on the occupied voxels (no hand adjustment) and draws the skeleton,
reprojected, on two of the camera images, next to a side view of the voxels with the skeleton.
It prints how much of the skeleton lies inside the occupied volume.

The grid box is found from the data: a coarse 4 cm fusion of a 4 m x 4 m x 2.4 m box, then a
2 cm grid around the occupied voxels with a 15 cm margin.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from blob_tracker.tracker import Tracker, TrackerParams
from occ_fusion.fusion import OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_msgs_py.fileio import save_figure_atomic
from occ_tools.seq4d import open_sequence

DEFAULT_DATA = Path(__file__).resolve().parents[3] / '..' / 'shared' / 'data' / 'grimage-dancer'
DEFAULT_OUT = Path(__file__).resolve().parents[3] / 'docs' / 'tracker_dancer.png'
FIGURE_CAMERAS = (0, 3)


def dancer_fit(data_dir, voxel_m: float = 0.02):
    """Fuse the dancer frame and initialise the tracker: ``(seq, grid, occ, points, result)``."""
    seq = open_sequence(data_dir)
    sils = [seq.read_silhouette(i, 0) for i in range(seq.num_cameras)]
    coarse = GridSpec((-2.0, -2.0, 0.0), (2.0, 2.0, 2.4), 0.04)
    occ = OccupancyFusion(seq.cameras, coarse).fuse_silhouettes(sils)
    idx = np.argwhere(occ > 0.5)
    if idx.size == 0:
        raise ValueError(f'{data_dir}: the silhouettes carve no occupied voxel')
    centres = coarse.min_xyz + (idx + 0.5) * coarse.voxel_size
    lo = np.maximum(centres.min(axis=0) - 0.15, [-2.0, -2.0, 0.0])
    hi = centres.max(axis=0) + 0.15
    grid = GridSpec(lo, hi, voxel_m)
    occ = OccupancyFusion(seq.cameras, grid).fuse_silhouettes(sils)
    flat = occ.reshape(-1)
    sel = np.flatnonzero(flat > 0.5)
    points = grid.centers()[sel]
    tracker = Tracker(TrackerParams(voxel_size_m=voxel_m))
    result = tracker.update(points, flat[sel].astype(np.float64), 0)
    return seq, grid, occ, points, result


def inside_share(grid: GridSpec, occ: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Whether each point (M, 3) falls in a voxel of occupancy above 0.5."""
    idx = np.floor((xyz - grid.min_xyz) / grid.voxel_size).astype(int)
    ok = np.all((idx >= 0) & (idx < np.array(grid.shape)), axis=1)
    out = np.zeros(len(xyz), dtype=bool)
    out[ok] = occ[idx[ok, 0], idx[ok, 1], idx[ok, 2]] > 0.5
    return out


def _draw_skeleton(ax, result, project):
    for start, end in result.bones:
        uv = project(np.array([start, end]))
        ax.plot(uv[:, 0], uv[:, 1], '-', color='#00e5ff', lw=2.5)
    uv = project(result.keypoints)
    ax.plot(uv[:, 0], uv[:, 1], 'o', color='#ffea00', ms=4, mec='k', mew=0.5)


def make_figure(data_dir, out_path) -> dict:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    seq, grid, occ, points, result = dancer_fit(data_dir)
    if result.state != 'tracking':
        raise RuntimeError(f'automatic initialisation found no person ({result.state})')
    # the skeleton inside the volume: joints, and points sampled along every bone
    samples = np.concatenate([s + np.linspace(0, 1, 11)[:, None] * (e - s)
                              for s, e in result.bones])
    stats = {'voxels': int(len(points)), 'height_m': float(np.ptp(points[:, 2]) + grid.voxel_size),
             'joints_inside': float(np.mean(inside_share(grid, occ, result.joint_positions))),
             'bone_samples_inside': float(np.mean(inside_share(grid, occ, samples))),
             'keypoints_inside': float(np.mean(inside_share(grid, occ, result.keypoints))),
             'fit_quality': float(result.fit_quality)}
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.6),
                             gridspec_kw={'width_ratios': [1.0, 1.0, 0.55]})
    for ax, cam in zip(axes[:2], FIGURE_CAMERAS, strict=True):
        img = seq.read_image(cam, 0)
        ax.imshow(img)
        camera = seq.cameras[cam]
        _draw_skeleton(ax, result, lambda xyz, c=camera: c.project(xyz)[0])
        ax.set_title(f'camera {cam}: skeleton reprojected')
        ax.set_xlim(0, camera.width)
        ax.set_ylim(camera.height, 0)
        ax.axis('off')
    ax = axes[2]
    ax.scatter(points[:, 0], points[:, 2], s=1, c='0.75')
    _draw_skeleton(ax, result, lambda xyz: xyz[:, [0, 2]])
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('z (m)')
    ax.set_title('occupied voxels (x-z) and skeleton')
    fig.suptitle('Automatic initialisation on the GrImage dancer frame (real silhouettes, 2 cm '
                 f'voxels): {100 * stats["bone_samples_inside"]:.0f} % of the skeleton inside '
                 'the occupied volume')
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    save_figure_atomic(fig, out_path, dpi=80)
    return stats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m occ_tools.figures.tracker', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--data', type=Path, default=DEFAULT_DATA.resolve())
    ap.add_argument('--out', type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f'no dancer data at {args.data}', file=sys.stderr)
        return 1
    stats = make_figure(args.data, args.out)
    print(f'wrote {args.out}')
    for k, v in stats.items():
        print(f'  {k}: {v:.3f}' if isinstance(v, float) else f'  {k}: {v}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
