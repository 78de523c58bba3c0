"""Pictures of the occupancy grid for the README (``python -m occ_fusion.figures``).

:func:`dancer_figure`: the real GrImage dancer frame (eight cameras, real silhouettes): the grid
from :meth:`OccupancyFusion.fuse_silhouettes`, its voxels above 0.5 projected into two of the
views over the images (colour = occupancy probability), and a side view of the voxels.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec

#: A box around the dancer of the GrImage frame (world metres, z up).
DANCER_GRID = GridSpec((-0.7, -2.3, 0.0), (1.3, -0.3, 2.0), 0.02)
DANCER_VIEWS = (0, 4)


def load_dancer(grimage_dir):
    """Cameras, RGB images and silhouettes (uint8, 255 = silhouette) of the GrImage frame."""
    import cv2

    from occ_msgs_py.seq4d import open_sequence

    seq = open_sequence(grimage_dir)
    n = len(seq.cameras)
    images = [seq.read_image(i, 0) for i in range(n)]
    silhouettes = [seq.read_silhouette(i, 0) for i in range(n)]
    for i, s in enumerate(silhouettes):
        if s is None:
            raise ValueError(f'{grimage_dir}: camera {i} has no silhouette')
        if s.ndim == 3:
            silhouettes[i] = cv2.cvtColor(s, cv2.COLOR_RGB2GRAY)
    return list(seq.cameras), images, [np.where(s > 0, 255, 0).astype(np.uint8)
                                       for s in silhouettes]


def fuse_dancer(grimage_dir, grid: GridSpec = DANCER_GRID, params: FusionParams | None = None):
    """The dancer's occupancy grid, (nx, ny, nz) float32, and the cameras and images."""
    cameras, images, silhouettes = load_dancer(grimage_dir)
    fusion = OccupancyFusion(cameras, grid, params)
    return fusion.fuse_silhouettes(silhouettes), cameras, images


def dancer_figure(grimage_dir, out_path, grid: GridSpec = DANCER_GRID) -> Path:
    """Write the README picture of the dancer (PNG, written to a temporary name then renamed)."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    prob, cameras, images = fuse_dancer(grimage_dir, grid)
    occupied = prob > 0.5
    centers = grid.centers().reshape(grid.shape + (3,))[occupied]
    p = prob[occupied]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6),
                             gridspec_kw={'width_ratios': [1.34, 1.34, 0.8]})
    for ax, cam_index in zip(axes[:2], DANCER_VIEWS, strict=True):
        cam = cameras[cam_index]
        px, _ = cam.project(centers)
        ax.imshow(images[cam_index])
        ax.scatter(px[:, 0], px[:, 1], c=p, s=0.3, cmap='viridis', vmin=0.5, vmax=1.0,
                   alpha=0.35, linewidths=0)
        ax.set_title(f'{cam.name or cam_index}: voxels p > 0.5 projected')
        ax.set_axis_off()
    sc = axes[2].scatter(centers[:, 0], centers[:, 2], c=p, s=0.5, cmap='viridis', vmin=0.5,
                         vmax=1.0, linewidths=0)
    axes[2].set_aspect('equal')
    axes[2].set_xlabel('x (m)')
    axes[2].set_ylabel('z (m)')
    axes[2].set_title(f'side view, {occupied.sum() * grid.voxel_volume * 1e3:.0f} L occupied')
    fig.colorbar(sc, ax=axes[2], label='p(occupied)')
    fig.suptitle('Bayesian occupancy grid, GrImage dancer (8 cameras, real silhouettes, '
                 f'{grid.voxel_size * 100:.0f} cm voxels)')
    fig.tight_layout()
    out_path = Path(out_path)
    tmp = out_path.with_name(out_path.stem + '.part' + out_path.suffix)
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, out_path)
    return out_path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m occ_fusion.figures', description=__doc__)
    p.add_argument('--grimage-dir', default='../shared/data/grimage-dancer')
    p.add_argument('--out', default='docs/fusion_dancer.png')
    args = p.parse_args(argv)
    if not Path(args.grimage_dir).is_dir():
        print(f'figures: {args.grimage_dir} is absent', file=sys.stderr)
        return 2
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    print(dancer_figure(args.grimage_dir, args.out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
