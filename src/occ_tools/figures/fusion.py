"""Pictures of the occupancy grid for the README (``python -m occ_tools.figures.fusion``).

:func:`dancer_figure`: the real GrImage dancer frame (eight cameras, real silhouettes): the grid
from :meth:`OccupancyFusion.fuse_silhouettes`, its voxels above 0.5 projected into two of the
views over the images (colour = occupancy probability), and a side view of the voxels.

:func:`shadow_figure` (``--shadow-seq SEQ_DIR``): one frame of a synthetic hard sequence, side
views of the grid with the paper's eq. 8 everywhere and with the shadow-tolerant term near the
floor (:mod:`occ_fusion.fusion`), true positives grey, false positives red, misses blue.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_msgs_py.fileio import save_figure_atomic

#: A box around the dancer of the GrImage frame (world metres, z up).
DANCER_GRID = GridSpec((-0.7, -2.3, 0.0), (1.3, -0.3, 2.0), 0.02)
DANCER_VIEWS = (0, 4)


def load_dancer(grimage_dir):
    """Cameras, RGB images and silhouettes (uint8, 255 = silhouette) of the GrImage frame."""
    import cv2

    from occ_tools.seq4d import open_sequence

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
    return save_figure_atomic(fig, out_path, dpi=90)


def shadow_figure(seq_dir, out_path, frame: int = 0) -> Path:
    """Write ``docs/fusion_shadow.png``: eq. 8 vs the shadow-tolerant term on one frame."""
    import dataclasses

    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from occ_fusion.background import BASELINE_SIGMA_FLOOR
    from occ_tools.bench.fusion import DEFAULT_MAX, DEFAULT_MIN, BenchData, iou

    grid = GridSpec(DEFAULT_MIN, DEFAULT_MAX, 0.02)
    data = BenchData(seq_dir, grid, frame + 1)
    truth = data.truth[frame]
    ours = FusionParams()
    runs = []
    for title, params, floor in (
            ("the paper's eq. 8 everywhere (floor 6 3 3)",
             dataclasses.replace(ours, shadow_height=0.0), BASELINE_SIGMA_FLOOR),
            (f'shadow-tolerant term below {ours.shadow_height * 100:.0f} cm (floor 4 3 3)',
             ours, None)):
        fusion = OccupancyFusion(data.cameras, grid, params, lookup=data.lookup)
        for i, bg in enumerate(data.raw_backgrounds if floor is not None else data.backgrounds):
            fusion.set_background(i, bg.with_floor(floor) if floor is not None else bg)
        runs.append((title, fusion.fuse(data.images[frame]) > 0.5))
    centers = grid.centers().reshape(grid.shape + (3,))
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), sharex=True, sharey=True)
    for ax, (title, occ) in zip(axes, runs, strict=True):
        for mask, colour, label in ((occ & truth, '0.6', 'true positive'),
                                    (occ & ~truth, 'tab:red', 'false positive'),
                                    (~occ & truth, 'tab:blue', 'miss')):
            pts = centers[mask]
            ax.scatter(pts[:, 0], pts[:, 2], s=0.6, c=colour, linewidths=0,
                       label=f'{label} ({mask.sum()})')
        ax.set_aspect('equal')
        ax.set_xlabel('x (m)')
        ax.set_title(f'{title}\nIoU {iou(occ, truth):.3f}', fontsize=10)
        ax.legend(loc='upper right', markerscale=12, fontsize=8)
    axes[0].set_ylabel('z (m)')
    fig.suptitle(f'{Path(seq_dir).name}, frame {frame}: side view of the voxels p > 0.5 '
                 '(8 cameras, 2 cm)')
    fig.tight_layout()
    return save_figure_atomic(fig, out_path, dpi=90)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m occ_tools.figures.fusion', description=__doc__)
    p.add_argument('--grimage-dir', default='../shared/data/grimage-dancer')
    p.add_argument('--out', default='docs/fusion_dancer.png')
    p.add_argument('--shadow-seq', metavar='SEQ_DIR',
                   help='instead: eq. 8 vs the shadow-tolerant term on this occ-synth sequence')
    p.add_argument('--frame', type=int, default=0, help='frame of --shadow-seq (default 0)')
    args = p.parse_args(argv)
    if args.shadow_seq is not None:
        out = args.out if args.out != p.get_default('out') else 'docs/fusion_shadow.png'
        try:
            print(shadow_figure(args.shadow_seq, out, args.frame))
        except (ValueError, FileNotFoundError) as exc:
            print(f'figures: {exc}', file=sys.stderr)
            return 2
        return 0
    if not Path(args.grimage_dir).is_dir():
        print(f'figures: {args.grimage_dir} is absent', file=sys.stderr)
        return 2
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    print(dancer_figure(args.grimage_dir, args.out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
