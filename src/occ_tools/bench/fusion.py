"""``occ-mocap bench-fusion SEQ_DIR``: speed and 3D IoU of the occupancy grid, side by side.

On a synthetic sequence (``occ-synth``) it measures, on the same in-memory inputs:

- ``fps``: our fusion from RGB images and background models, everything per frame: by default
  the coarse-to-fine grid (:class:`occ_fusion.multires.CoarseFineFusion`, ``--coarse-factor``
  2, ``--refine-threshold``), with ``--coarse-factor 1`` the full grid;
- ``full_grid_fps``, ``full_grid_iou``: the full grid (:meth:`OccupancyFusion.fuse`: eqs. 2-8
  at every pixel of the region of interest, window sums, gather and sum, sigmoid at every
  voxel) on the same inputs, and ``full_grid_mismatch_voxels``: voxels on the other side of
  ``--threshold`` in ours (mean per frame; 0 with ``--coarse-factor 1``);
- ``reference_fps``: :func:`occ_fusion.reference.reference_fuse`, the straightforward
  Algorithm 1 (on ``--reference-frames`` frames: it is slow), and the largest difference between
  it and ours over the voxels ours evaluates (``reference_max_abs_diff``; they compute the same
  thing) and over the full grid (``full_grid_reference_max_abs_diff``);
- ``visual_hull_fps``: the binary visual hull (threshold background subtraction, then carving);
- ``paper_term_fps``, ``paper_term_iou``: the same fusion with the paper's image formation
  (eq. 8 at every height, ``shadow_height = 0``), on the same images; it and the visual hull use
  the background sigma floor at which they are best (``--baseline-sigma-floor``, 6 3 3), ours
  its own (``--sigma-floor``, 4 3 3);
- ``iou``, ``visual_hull_iou``, ``ideal_visual_hull_iou``: 3D IoU against the true body volume
  (:meth:`Body.contains` at the voxel centres), ours thresholded at ``--threshold`` (0.5), the
  visual hull, and the visual hull carved from the true silhouettes (the ceiling of any
  silhouette-based method); means over the frames;
- with ``--follow``, ``follow``: the grid that follows the person (:mod:`occ_fusion.follow`, the
  node's default) on the same images, frames run ``--follow-repeats`` times (its box moves):
  median ms per frame of the frames that only fuse the box and of those that also search the
  capture volume, the mean with a search every ``--search-period`` frames, the volume (m3);
- ``profile``: where the time goes per frame (ms): the full grid's per-pixel terms, window sums,
  gather + sigmoid, and the coarse-to-fine grid's coarse pass (``coarse_pass_ms``, with the
  pixel terms it needs), refinement (``refine_ms``: cells to refine, their tables the first
  time) and fine pass (``fine_pass_ms``, with the pixel terms it adds); ``refined_cells_mean``,
  ``evaluated_voxels_mean``: how much of the grid the coarse-to-fine grid evaluates.

Images and silhouettes are read before any timing starts; the first call of each method is a
warm-up (numba compiles or loads its cache) and is not timed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numba
import numpy as np

from occ_fusion.background import BASELINE_SIGMA_FLOOR, DEFAULT_SIGMA_FLOOR, BackgroundModel
from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.lookup import VoxelLookup
from occ_fusion.multires import CoarseFineFusion
from occ_fusion.reference import reference_fuse
from occ_fusion.visual_hull import DEFAULT_THRESHOLD, VisualHull

DEFAULT_MIN = (-1.0, -1.0, 0.0)
DEFAULT_MAX = (1.0, 1.0, 2.0)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean grids (1.0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def true_occupancy(body, grid: GridSpec, frame: int) -> np.ndarray:
    """Voxels whose centre lies inside the body in ``frame``, shape grid.shape, bool.

    Only the voxels inside the body's bounding box (grown by a voxel) are tested.
    """
    lo, hi = body.bounds(frame)
    xs, ys, zs = grid.axis_centers()
    sel = [np.nonzero((c >= lo[a] - grid.voxel_size) & (c <= hi[a] + grid.voxel_size))[0]
           for a, c in enumerate((xs, ys, zs))]
    out = np.zeros(grid.shape, dtype=bool)
    if any(s.size == 0 for s in sel):
        return out
    gx, gy, gz = np.meshgrid(xs[sel[0]], ys[sel[1]], zs[sel[2]], indexing='ij')
    pts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    inside = body.contains(pts, frame).reshape(gx.shape)
    out[np.ix_(sel[0], sel[1], sel[2])] = inside
    return out


class BenchData:
    """A sequence's cameras, background models, frames, true silhouettes and true volumes."""

    def __init__(self, seq_dir, grid: GridSpec, frames: int | None,
                 sigma_floor=DEFAULT_SIGMA_FLOOR, baseline_sigma_floor=BASELINE_SIGMA_FLOOR):
        from occ_tools.seq4d import open_sequence
        from occ_tools.synth.body import load_body

        seq = open_sequence(seq_dir)
        self.seq_dir = seq_dir
        self.cameras = list(seq.cameras)
        self.grid = grid
        n = len(seq.frame_numbers) if frames is None else min(frames, len(seq.frame_numbers))
        if n < 1:
            raise ValueError(f'{seq_dir}: the sequence has no frames')
        if seq.num_background_frames < 1:
            raise ValueError(f'{seq_dir}: the sequence has no background frames')
        # learned with a negligible floor, so that other floors can be tried without re-reading
        self.raw_backgrounds = [
            BackgroundModel.from_frames(
                (seq.read_background(i, j) for j in range(seq.num_background_frames)),
                sigma_floor=0.25)
            for i in range(len(self.cameras))]
        self.backgrounds = [b.with_floor(sigma_floor) for b in self.raw_backgrounds]
        # the baselines (paper's eq. 8 term, binary visual hull) at the floor that suits them
        self.baseline_backgrounds = [b.with_floor(baseline_sigma_floor)
                                     for b in self.raw_backgrounds]
        self.images = [[seq.read_image(i, f) for i in range(len(self.cameras))] for f in range(n)]
        self.silhouettes = [[seq.read_silhouette(i, f) for i in range(len(self.cameras))]
                            for f in range(n)]
        body = load_body(seq.body_path)
        self.truth = [true_occupancy(body, grid, f) for f in range(n)]
        self.lookup = VoxelLookup(self.cameras, grid)

    @property
    def num_frames(self) -> int:
        return len(self.images)


def _timed(fn, items):
    """Call ``fn`` on each item after one untimed warm-up.

    Returns (results, mean seconds per call, fastest call in seconds): on a machine shared with
    other processes the fastest call is the closer estimate of the uncontended speed.
    """
    fn(items[0])
    results, times = [], []
    for item in items:
        t0 = time.perf_counter()
        results.append(fn(item))
        times.append(time.perf_counter() - t0)
    return results, float(np.mean(times)), float(np.min(times))


def profile_fusion(fusion: OccupancyFusion, images_per_frame) -> dict:
    """Milliseconds per frame in each stage of :meth:`OccupancyFusion.fuse`."""
    stages = {'pixel_terms_ms': 0.0, 'window_sums_ms': 0.0, 'gather_sigmoid_ms': 0.0}
    active = np.ones(fusion.num_cameras, dtype=np.bool_)
    fusion.fuse(images_per_frame[0])
    for images in images_per_frame:
        for i, image in enumerate(images):
            t0 = time.perf_counter()
            d = fusion.pixel_log_ratios(i, image)
            ds = fusion.shadow_log_ratios(i, image) if fusion.shadow_layers else None
            t1 = time.perf_counter()
            fusion._window_into_buffer(i, d)
            if ds is not None and ds.size:
                fusion._window_into_buffer(i, ds, shadow=True)
            t2 = time.perf_counter()
            stages['pixel_terms_ms'] += t1 - t0
            stages['window_sums_ms'] += t2 - t1
        t0 = time.perf_counter()
        fusion._fuse_buffer(active, shadow=True)
        stages['gather_sigmoid_ms'] += time.perf_counter() - t0
    n = len(images_per_frame)
    return {k: 1e3 * v / n for k, v in stages.items()}


def profile_coarse_fine(fusion: CoarseFineFusion, images_per_frame) -> dict:
    """Milliseconds per frame in each step of :meth:`CoarseFineFusion.fuse`, and how much of
    the grid it evaluates."""
    from occ_fusion import multires

    stages = {'coarse_pass_ms': 0.0, 'refine_ms': 0.0, 'fine_pass_ms': 0.0}
    step = {'_coarse_first_pass': 'coarse_pass_ms', '_coarse_camera_pass': 'coarse_pass_ms',
            '_mark_refined': 'refine_ms', '_collect_marked': 'refine_ms',
            'project_lattice': 'refine_ms', '_fine_camera_pass': 'fine_pass_ms',
            '_clear': 'fine_pass_ms', '_scatter': 'fine_pass_ms'}
    originals = {name: getattr(multires, name) for name in step}

    def timed(name):
        kernel = originals[name]

        def call(*args):
            t0 = time.perf_counter()
            result = kernel(*args)
            stages[step[name]] += time.perf_counter() - t0
            return result
        return call

    fusion.fuse(images_per_frame[0])
    refined = []
    try:
        for name in step:
            setattr(multires, name, timed(name))
        for images in images_per_frame:
            fusion.fuse(images)
            refined.append(fusion.refined_cells)
    finally:
        for name, kernel in originals.items():
            setattr(multires, name, kernel)
    n = len(images_per_frame)
    out = {k: 1e3 * v / n for k, v in stages.items()}
    out['refined_cells_mean'] = float(np.mean(refined))
    out['evaluated_voxels_mean'] = float(np.mean(refined)) * fusion.factor ** 3
    return out


def bench_follow(data: BenchData, params: FusionParams, search_period: int = 5,
                 repeats: int = 3) -> dict:
    """Milliseconds per frame of :class:`FollowingFusion` on the sequence (module docstring)."""
    from occ_fusion.follow import FollowingFusion, FollowParams

    fusion = FollowingFusion(data.cameras, params, FollowParams(
        voxel_size=data.grid.voxel_size, search_period=search_period))
    for i, bg in enumerate(data.backgrounds):
        fusion.set_background(i, bg)
    fusion.fuse(data.images[0])
    box, search = [], []
    for _ in range(repeats):
        for images in data.images:
            t0 = time.perf_counter()
            fusion.fuse(images)
            (search if fusion.searched else box).append(time.perf_counter() - t0)
    v = fusion.volume
    return {'box_ms_median': 1e3 * float(np.median(box)) if box else None,
            'search_ms_median': 1e3 * float(np.median(search)) if search else None,
            'mean_ms': 1e3 * float(np.mean(box + search)),
            'search_period': search_period,
            'volume_m3': float(np.prod(v.max_xyz - v.min_xyz)),
            'box': fusion.box_grid.to_dict()}


def make_fusion(data: BenchData, params: FusionParams, coarse_factor: int,
                refine_threshold: float):
    """The fusion under test: coarse to fine, or the full grid for ``coarse_factor`` 1."""
    if coarse_factor == 1:
        return OccupancyFusion(data.cameras, data.grid, params, lookup=data.lookup)
    return CoarseFineFusion(data.cameras, data.grid, params, factor=coarse_factor,
                            refine_threshold=refine_threshold)


def run_bench(data: BenchData, params: FusionParams, threshold: float = 0.5,
              vh_threshold: float = DEFAULT_THRESHOLD, reference_frames: int = 1,
              coarse_factor: int = 2, refine_threshold: float = 0.5) -> dict:
    """Every figure of the module docstring, as a dict."""
    fusion = make_fusion(data, params, coarse_factor, refine_threshold)
    full = OccupancyFusion(data.cameras, data.grid, params, lookup=data.lookup)
    hull = VisualHull(data.cameras, data.grid, vh_threshold, lookup=data.lookup)
    for i, bg in enumerate(data.backgrounds):
        fusion.set_background(i, bg)
        full.set_background(i, bg)
    for i, bg in enumerate(data.baseline_backgrounds):
        hull.set_background(i, bg)

    probs, t_ours, t_ours_best = _timed(lambda ims: fusion.fuse(ims).copy(), data.images)
    full_probs, t_full, _ = _timed(lambda ims: full.fuse(ims).copy(), data.images)
    # the paper's image formation (eq. 8 at every height) on the same inputs, for comparison
    paper_params = dataclasses.replace(params, shadow_height=0.0)
    paper = make_fusion(data, paper_params, coarse_factor, refine_threshold)
    for i, bg in enumerate(data.baseline_backgrounds):
        paper.set_background(i, bg)
    paper_probs, t_paper, _ = _timed(lambda ims: paper.fuse(ims) > threshold, data.images)
    hulls, t_vh, _ = _timed(hull.from_images, data.images)
    ideal = [hull.carve([s > 0 for s in sils]) for sils in data.silhouettes]
    profile = profile_fusion(full, data.images)
    if isinstance(fusion, CoarseFineFusion):
        profile.update(profile_coarse_fine(fusion, data.images))

    nref = max(1, min(reference_frames, data.num_frames))
    t_ref = 0.0
    ref_diff = 0.0
    full_ref_diff = 0.0
    for f in range(nref):
        t0 = time.perf_counter()
        ref = reference_fuse(data.cameras, data.grid, params, data.backgrounds, data.images[f])
        t_ref += time.perf_counter() - t0
        evaluated = probs[f] > 0   # a voxel ours evaluates has p >= sigmoid(-60) > 0
        if np.any(evaluated):
            ref_diff = max(ref_diff, float(np.abs(ref - probs[f])[evaluated].max()))
        full_ref_diff = max(full_ref_diff, float(np.abs(ref - full_probs[f]).max()))
    t_ref /= nref

    truth = data.truth
    return {
        'sequence': str(data.seq_dir),
        'frames': data.num_frames,
        'cameras': len(data.cameras),
        'image_size': [data.cameras[0].width, data.cameras[0].height],
        'voxels': data.grid.num_voxels,
        'grid': data.grid.to_dict(),
        'params': params.to_dict(),
        'threshold': threshold,
        'visual_hull_threshold': vh_threshold,
        'sigma_floor': [float(v) for v in data.backgrounds[0].sigma_floor],
        'baseline_sigma_floor': [float(v) for v in data.baseline_backgrounds[0].sigma_floor],
        'fps': 1.0 / t_ours,
        'fps_fastest_frame': 1.0 / t_ours_best,
        'reference_fps': 1.0 / t_ref,
        'reference_frames': nref,
        'speedup_vs_reference': t_ref / t_ours,
        'reference_max_abs_diff': ref_diff,
        'full_grid_reference_max_abs_diff': full_ref_diff,
        'coarse_factor': coarse_factor,
        'refine_threshold': refine_threshold,
        'full_grid_fps': 1.0 / t_full,
        'full_grid_iou': float(np.mean([iou(p > threshold, t)
                                        for p, t in zip(full_probs, truth, strict=True)])),
        'full_grid_mismatch_voxels': float(np.mean([
            np.count_nonzero((p > threshold) != (q > threshold))
            for p, q in zip(probs, full_probs, strict=True)])),
        'speedup_vs_full_grid': t_full / t_ours,
        'visual_hull_fps': 1.0 / t_vh,
        'paper_term_fps': 1.0 / t_paper,
        'paper_term_iou': float(np.mean([iou(p, t) for p, t in zip(paper_probs, truth,
                                                                      strict=True)])),
        'iou': float(np.mean([iou(p > threshold, t) for p, t in zip(probs, truth, strict=True)])),
        'visual_hull_iou': float(np.mean([iou(h, t) for h, t in zip(hulls, truth, strict=True)])),
        'ideal_visual_hull_iou': float(np.mean([iou(h, t) for h, t in zip(ideal, truth,
                                                                           strict=True)])),
        'true_voxels_mean': float(np.mean([np.count_nonzero(t) for t in truth])),
        'profile': profile,
        'threads': numba.get_num_threads(),
        'load_average_1min': os.getloadavg()[0],
    }


def format_table(r: dict) -> str:
    p = r['profile']
    lines = [
        f"sequence {r['sequence']}: {r['frames']} frames, {r['cameras']} cameras "
        f"{r['image_size'][0]}x{r['image_size'][1]}, {r['voxels']} voxels "
        f"({r['grid']['voxel_size']} m)",
        f"{'method':<28}{'fps':>10}{'IoU':>10}",
        f"{'occupancy grid (ours)':<28}{r['fps']:>10.1f}{r['iou']:>10.3f}"
        f"   (fastest frame {r['fps_fastest_frame']:.1f} fps; "
        + (f"coarse factor {r['coarse_factor']}, refine threshold {r['refine_threshold']})"
           if r['coarse_factor'] > 1 else 'the full grid)'),
        f"{'  full grid':<28}{r['full_grid_fps']:>10.1f}{r['full_grid_iou']:>10.3f}"
        f"   ({r['speedup_vs_full_grid']:.1f}x slower; "
        f"{r['full_grid_mismatch_voxels']:.1f} voxels per frame on the other side of the "
        f"threshold)",
        f"{'  same, eq. 8 everywhere':<28}{r['paper_term_fps']:>10.1f}{r['paper_term_iou']:>10.3f}"
        f"   (the paper's image formation)",
        f"{'reference Algorithm 1':<28}{r['reference_fps']:>10.2f}{'(same)':>10}",
        f"{'binary visual hull':<28}{r['visual_hull_fps']:>10.1f}{r['visual_hull_iou']:>10.3f}",
        f"{'ideal visual hull (true)':<28}{'':>10}{r['ideal_visual_hull_iou']:>10.3f}",
        f"speed-up vs reference: {r['speedup_vs_reference']:.0f}x "
        f"(max |difference| {r['reference_max_abs_diff']:.1e})",
        f"IoU / ideal: {r['iou'] / max(r['ideal_visual_hull_iou'], 1e-12):.3f}",
        f"numba threads {r['threads']}, load average {r['load_average_1min']:.1f} "
        f"(other processes on the cores slow the parallel kernels)",
        f"profile per frame, full grid: pixel terms {p['pixel_terms_ms']:.1f} ms, window sums "
        f"{p['window_sums_ms']:.1f} ms, gather + sigmoid {p['gather_sigmoid_ms']:.1f} ms",
    ]
    if 'coarse_pass_ms' in p:
        lines.append(f"profile per frame, coarse to fine: coarse pass "
                     f"{p['coarse_pass_ms']:.1f} ms, refinement {p['refine_ms']:.1f} ms, "
                     f"fine pass {p['fine_pass_ms']:.1f} ms "
                     f"({p['evaluated_voxels_mean']:.0f} of {r['voxels']} voxels evaluated)")
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    d = FusionParams()
    p = argparse.ArgumentParser(
        prog='occ-mocap bench-fusion',
        description='Occupancy-grid fusion on a synthetic sequence: our fps, the reference '
                    'Algorithm 1 and a binary visual hull on the same inputs, and 3D IoU '
                    'against the true body volume.')
    p.add_argument('seq_dir', metavar='SEQ_DIR', help='sequence written by occ-synth')
    p.add_argument('--voxel', type=float, default=0.02, help='voxel size, m (default 0.02)')
    p.add_argument('--min', type=float, nargs=3, default=DEFAULT_MIN, metavar=('X', 'Y', 'Z'),
                   help='grid minimum corner, m (default -1 -1 0)')
    p.add_argument('--max', type=float, nargs=3, default=DEFAULT_MAX, metavar=('X', 'Y', 'Z'),
                   help='grid maximum corner, m (default 1 1 2)')
    p.add_argument('--frames', type=int, default=10, help='frames to use (default 10)')
    p.add_argument('--reference-frames', type=int, default=1,
                   help='frames on which to time the slow reference (default 1)')
    p.add_argument('--threshold', type=float, default=0.5,
                   help='occupancy threshold for our IoU (default 0.5)')
    p.add_argument('--vh-threshold', type=float, default=DEFAULT_THRESHOLD,
                   help='visual hull: squared Mahalanobis threshold (default %(default)s)')
    p.add_argument('--sigma-floor', type=float, nargs='+', default=list(DEFAULT_SIGMA_FLOOR),
                   metavar='S', help='background sigma floor, 8-bit units: one value or Y U V '
                                     '(default %(default)s)')
    p.add_argument('--baseline-sigma-floor', type=float, nargs='+',
                   default=list(BASELINE_SIGMA_FLOOR), metavar='S',
                   help='sigma floor of the two baselines (eq. 8 at every height, '
                        'the binary visual hull), their best (default %(default)s)')
    p.add_argument('--coarse-factor', type=int, default=2,
                   help='fine voxels per coarse cell edge of our fusion; 1 = the full grid '
                        '(default %(default)s)')
    p.add_argument('--refine-threshold', type=float, default=0.5,
                   help='coarse probability from which a cell is refined (default %(default)s)')
    p.add_argument('--follow', action='store_true',
                   help='also time the grid that follows the person (the node default)')
    p.add_argument('--search-period', type=int, default=5,
                   help='--follow: frames between searches of the volume (default %(default)s)')
    p.add_argument('--threads', type=int, default=None,
                   help='numba threads (default: all cores; 1 is steadier on a busy machine)')
    for name, help_ in (('P_D', 'detection probability'), ('P_FA', 'false-alarm probability'),
                        ('p_S', 'p(S=1), sampling'), ('p_R', 'p(R=1), external cause'),
                        ('prior', 'voxel prior')):
        p.add_argument(f'--{name}', type=float, default=getattr(d, name),
                       help=f'{help_} (default %(default)s)')
    p.add_argument('--k', type=int, default=d.k, help='window side (default %(default)s)')
    p.add_argument('--shadow-height', type=float, default=d.shadow_height,
                   help='m: voxels below it use the shadow-tolerant background term; 0 = eq. 8 '
                        'everywhere (default %(default)s)')
    p.add_argument('--alpha-min', type=float, default=d.shadow_alpha_min,
                   help='darkest brightness factor of the shadowed background '
                        '(default %(default)s)')
    p.add_argument('--alpha-max', type=float, default=d.shadow_alpha_max,
                   help='brightest brightness factor (default %(default)s)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.threads is not None:
            if args.threads < 1:
                raise ValueError(f'--threads must be >= 1, got {args.threads}')
            numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
        params = FusionParams(P_D=args.P_D, P_FA=args.P_FA, p_S=args.p_S, p_R=args.p_R,
                              k=args.k, prior=args.prior, shadow_height=args.shadow_height,
                              shadow_alpha_min=args.alpha_min, shadow_alpha_max=args.alpha_max)
        grid = GridSpec(args.min, args.max, args.voxel)
        if args.frames < 1:
            raise ValueError(f'--frames must be >= 1, got {args.frames}')
        data = BenchData(args.seq_dir, grid, args.frames, sigma_floor=args.sigma_floor,
                         baseline_sigma_floor=args.baseline_sigma_floor)
        if args.coarse_factor < 1:
            raise ValueError(f'--coarse-factor must be >= 1, got {args.coarse_factor}')
        result = run_bench(data, params, args.threshold, args.vh_threshold,
                           args.reference_frames, args.coarse_factor, args.refine_threshold)
        if args.follow:
            result['follow'] = bench_follow(data, params, args.search_period)
    except (ValueError, FileNotFoundError) as exc:
        print(f'occ-mocap bench-fusion: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(result))
        if 'follow' in result:
            f = result['follow']
            print(f"following grid ({f['volume_m3']:.0f} m3 capture volume): box only "
                  f"{f['box_ms_median']:.1f} ms, with a search {f['search_ms_median'] or 0:.1f} "
                  f"ms, mean {f['mean_ms']:.1f} ms per frame (search every "
                  f"{f['search_period']} frames)")
    return 0


if __name__ == '__main__':
    sys.exit(main())
