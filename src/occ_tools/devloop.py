"""Offline development loop: sequence -> fusion -> tracker -> error against the ground truth.

Not the ROS pipeline (that is ``occ-mocap run`` / ``occ-mocap eval``): this drives the pure
classes directly, so that the tracker can be measured and tuned in seconds. The fused grids are
cached (sparse: voxels above 0.05) under ``--cache`` (default ``/tmp/blob_tracker_cache``).

Usage::

    occ-mocap devloop SEQ_DIR [--drop-camera I] [--set NAME=VALUE ...] [--json]
                               [--plot PNG] [--fusion full|coarse|follow]
                               [--grid-min X Y Z --grid-max X Y Z] [--seeds N]
                               [--props YAML]

prints MPJPE (mm) per keypoint and overall, PCK at 50 and 100 mm, lost frames, the metrics of
:mod:`occ_tools.pose_metrics` (PA-MPJPE, bone-length error, jitter against the truth's, lag, the
bias of each keypoint in the body frame), the same after the offline zero-lag smoother
(``smoothed``, :mod:`occ_tools.keypoint_smoothing`) and the tracker's time per frame (mean,
median, 95th percentile, and per stage). ``--seeds N`` also tracks with the N-1 CCD seeds
after ``tracker.ccd_seed`` (seeds 0 .. N-1 by default) and reports the MPJPE's mean, sd and
range over the N and each keypoint's mean (``seeds`` in the JSON; every other figure is of the
first seed): one run says little, another seed moves a sequence by several millimetres.
``--plot`` writes the error per frame (re-initialisations marked) and per keypoint as a PNG.
``--fusion``: the full grid of the box ``--grid-min`` .. ``--grid-max`` (default, the synthetic
capture space), that box coarse to fine (the fusion node's ``grid_mode: fixed``), or the grid
that follows the person through the capture volume (the node's default ``grid_mode: follow``,
its default parameters).
``--props``: static props the fusion knows (:mod:`occ_fusion.props`; ``occ-synth --set
chair=true`` writes ``SEQ/props.yaml``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import yaml

from blob_tracker.tracker import Tracker, TrackerParams
from occ_fusion.background import BackgroundModel
from occ_fusion.follow import FollowingFusion
from occ_fusion.fusion import OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.multires import CoarseFineFusion
from occ_fusion.props import Props
from occ_msgs_py.fileio import save_figure_atomic
from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.keypoint_smoothing import DEFAULT_WINDOW, smooth_centred
from occ_tools.pose_metrics import sequence_metrics
from occ_tools.seq4d import open_sequence
from occ_tools.trc import read_trc

#: The synthetic capture space (occ_tools.synth.rig) with a margin, 2 cm voxels.
DEFAULT_GRID = GridSpec((-1.6, -1.6, 0.0), (1.6, 1.6, 2.1), 0.02)
CACHE_THRESHOLD = 0.05
FUSIONS = ('full', 'coarse', 'follow')


def _make_fusion(kind: str, cameras, grid: GridSpec, props: Props | None = None):
    if kind == 'full':
        return OccupancyFusion(cameras, grid, props=props)
    if kind == 'coarse':
        return CoarseFineFusion(cameras, grid, props=props)
    if kind == 'follow':
        return FollowingFusion(cameras, props=props)
    raise ValueError(f'fusion must be one of {FUSIONS}, got {kind!r}')


def _occupied(fusion, occ) -> tuple[np.ndarray, np.ndarray]:
    """Centres (float32, m) and probabilities of the voxels above CACHE_THRESHOLD."""
    if isinstance(fusion, FollowingFusion):
        grid, sel = fusion.box_grid, fusion.occupied(CACHE_THRESHOLD)
    elif isinstance(fusion, CoarseFineFusion):
        grid, sel = fusion.box_grid, fusion.occupied(CACHE_THRESHOLD)
    else:
        grid = fusion.grid
        sel = np.flatnonzero(occ.reshape(-1) > CACHE_THRESHOLD)
    ijk = np.stack(np.unravel_index(sel, grid.shape), axis=1)
    centres = (grid.min_xyz + (ijk + 0.5) * grid.voxel_size).astype(np.float32)
    return centres, occ.reshape(-1)[sel]


def fused_frames(seq_dir, grid: GridSpec = DEFAULT_GRID, drop_camera: int | None = None,
                 cache_dir='/tmp/blob_tracker_cache', frames: int | None = None,
                 silhouettes: bool = False, progress=None, fusion_kind: str = 'full',
                 props: Props | None = None):
    """Per frame ``(points (N, 3), weights (N,))`` of the fused grid (voxels above 0.05).

    Colour images are fused against background models learned from the sequence's empty-scene
    frames (``silhouettes=False``), or the sequence's silhouettes are fused. ``fusion_kind``:
    one of :data:`FUSIONS` (module docstring; ``grid`` is unused by ``follow``). ``props``:
    static props the fusion knows (:mod:`occ_fusion.props`).
    """
    seq = open_sequence(seq_dir)
    n = seq.num_frames if frames is None else min(frames, seq.num_frames)
    spec = [str(Path(seq_dir).resolve()), grid.to_dict(), drop_camera, silhouettes]
    if fusion_kind != 'full':   # (the cache keys of the full grid stay as they were)
        spec.append(fusion_kind)
    if props is not None and len(props):
        spec.append({**props.to_dict(), 'hide': True})
    key = hashlib.sha1(json.dumps(spec).encode()).hexdigest()[:12]
    cache = Path(cache_dir) / f'{Path(seq_dir).name}_{key}'
    cache.mkdir(parents=True, exist_ok=True)
    fusion = None
    out = []
    for f in range(n):
        path = cache / f'{f:06d}.npz'
        if path.exists():
            with np.load(path) as d:
                out.append((d['points'], d['weights']))
            continue
        if fusion is None:
            fusion = _make_fusion(fusion_kind, list(seq.cameras), grid, props)
            if not silhouettes:
                for i in range(seq.num_cameras):
                    bg = BackgroundModel.from_frames(
                        seq.read_background(i, j) for j in range(seq.num_background_frames))
                    fusion.set_background(i, bg)
        cams = range(seq.num_cameras)
        if silhouettes:
            occ = fusion.fuse_silhouettes([None if i == drop_camera else seq.read_silhouette(i, f)
                                           for i in cams])
        else:
            occ = fusion.fuse([None if i == drop_camera else seq.read_image(i, f) for i in cams])
        centres, probs = _occupied(fusion, occ)
        pts, w = centres.astype(np.float64), probs.astype(np.float64)
        # a name of this writer's own: two runs fusing the same sequence at once each write
        # their file whole and the last rename wins (the same voxels)
        tmp = cache / f'{f:06d}.part{uuid.uuid4().hex}.npz'
        np.savez(tmp, points=pts.astype(np.float32), weights=w.astype(np.float32))
        tmp.replace(path)
        out.append((pts, w))
        if progress:
            progress(f'fused frame {f + 1}/{n}')
    return [(p.astype(np.float64), w.astype(np.float64)) for p, w in out], seq


def mpjpe_table(pred, truth) -> dict:
    """Errors of predicted keypoints (F, 15, 3) against the truth, NaN rows are lost frames."""
    err = np.linalg.norm(pred - truth, axis=-1) * 1e3
    ok = np.all(np.isfinite(err), axis=1)
    e = err[ok]
    return {
        'frames': int(len(err)), 'lost_frames': int(np.sum(~ok)),
        'mpjpe_mm': float(np.mean(e)) if e.size else float('nan'),
        'median_mm': float(np.median(e)) if e.size else float('nan'),
        'pck50': float(np.mean(e < 50.0)) if e.size else 0.0,
        'pck100': float(np.mean(e < 100.0)) if e.size else 0.0,
        'per_keypoint_mm': {k: float(np.mean(e[:, i])) if e.size else float('nan')
                            for i, k in enumerate(KEYPOINT_NAMES)},
        'per_frame_mm': [float(v) for v in np.where(ok, np.nanmean(err, axis=1), np.nan)],
        **sequence_metrics(pred, truth),
    }


def smoothed_table(pred, truth, window: int = DEFAULT_WINDOW) -> dict:
    """MPJPE, PA-MPJPE, PCK@100, jitter and lag of the keypoints after the offline zero-lag
    smoother (:func:`occ_tools.keypoint_smoothing.smooth_centred`)."""
    smooth = smooth_centred(pred, window)
    base = mpjpe_table(smooth, truth)
    return {'window': window, **{k: base[k] for k in (
        'mpjpe_mm', 'pa_mpjpe_mm', 'pck100', 'jitter_mm', 'jitter_ratio', 'lag_frames',
        'debiased_mpjpe_mm')}}


def run_tracker(frames, params: TrackerParams, fps: float, cameras=None):
    """Track every frame; returns (keypoints (F, 15, 3) with NaN where not tracking, results).
    ``cameras``: those the frames were fused from, for the arm check's silhouettes
    (:meth:`blob_tracker.tracker.Tracker.set_cameras`; None: without them)."""
    tracker = Tracker(params)
    tracker.set_cameras(cameras)
    kps = np.full((len(frames), len(KEYPOINT_NAMES), 3), np.nan)
    results = []
    for f, (p, w) in enumerate(frames):
        r = tracker.update(p, w, int(round(f / fps * 1e9)))
        results.append(r)
        if r.state == 'tracking' and r.keypoints is not None:
            kps[f] = r.keypoints
    return kps, results, tracker


def seed_spread(frames, truth, params: TrackerParams, fps: float, count: int,
                first: dict, cameras=None) -> dict:
    """The MPJPE over the CCD seeds ``params.ccd_seed`` (already tracked: ``first``, its
    :func:`mpjpe_table`) and the next ``count - 1``: how much of a figure the solver's restart
    kicks decide (``--seeds``).

    Returns ``{'count', 'ccd_seeds', 'mpjpe_mm' (one per seed), 'mean_mm', 'sd_mm' (sample
    standard deviation), 'min_mm', 'max_mm', 'lost_frames' (one per seed),
    'per_keypoint_mm' (each keypoint's MPJPE, the mean over the seeds)}``.
    """
    if count < 1:
        raise ValueError(f'--seeds must be >= 1, got {count}')
    seeds = [params.ccd_seed + k for k in range(count)]
    values, lost = [first['mpjpe_mm']], [first['lost_frames']]
    keypoints = [first['per_keypoint_mm']]
    for seed in seeds[1:]:
        kps, _, _ = run_tracker(frames, dataclasses.replace(params, ccd_seed=seed), fps, cameras)
        t = mpjpe_table(kps, truth)
        values.append(t['mpjpe_mm'])
        lost.append(t['lost_frames'])
        keypoints.append(t['per_keypoint_mm'])
    v = np.array(values)
    return {'count': count, 'ccd_seeds': seeds, 'mpjpe_mm': [float(x) for x in v],
            'mean_mm': float(v.mean()), 'sd_mm': float(v.std(ddof=1)) if count > 1 else 0.0,
            'min_mm': float(v.min()), 'max_mm': float(v.max()), 'lost_frames': lost,
            'per_keypoint_mm': {k: float(np.mean([kp[k] for kp in keypoints]))
                                for k in first['per_keypoint_mm']}}


def arm_chain_table(tracker, truth) -> dict:
    """The subject's arm as the tracker ended up measuring it against the ground truth's.

    ``arm_chain_mm``: upper arm + forearm of the tracker's final model (left side; both sides
    are scaled alike); ``arm_chain_truth_mm``: the median over the frames of shoulder -> elbow
    -> wrist in the ground truth, mean of both sides.
    """
    model = tracker.model
    if model is None:
        return {}
    k = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    chains = []
    for side in 'lr':
        s, e, w = (truth[:, k[f'{side}_{j}']] for j in ('shoulder', 'elbow', 'wrist'))
        chains.append(np.median(np.linalg.norm(e - s, axis=1) + np.linalg.norm(w - e, axis=1)))
    own = sum(model.lengths[model.joint_index(f'l_{j}')]
              for j in ('shoulder_rotation', 'elbow_flexion'))
    return {'arm_chain_mm': 1e3 * float(own), 'arm_chain_truth_mm': 1e3 * float(np.mean(chains))}


def timing_table(results) -> dict:
    steady = [r for r in results if not r.reinitialised and r.state == 'tracking']
    if not steady:
        return {}
    total = np.array([r.timings_ms['total'] for r in steady])
    table = {'mean_ms': float(total.mean()), 'median_ms': float(np.median(total)),
             'p95_ms': float(np.percentile(total, 95)), 'max_ms': float(total.max())}
    keys = ['em', 'goals', 'ik', 'realign', 'quality']
    keys += sorted({k for r in steady for k in r.timings_ms} - set(keys) - {'total', 'init'})
    for key in keys:
        table[f'{key}_ms'] = float(np.mean([r.timings_ms.get(key, 0.0) for r in steady]))
    table['other_ms'] = table['mean_ms'] - sum(table[f'{k}_ms'] for k in keys)
    inits = [r.timings_ms['total'] for r in results if r.reinitialised]
    if inits:
        table['init_ms'] = float(np.mean(inits))
    return table


def plot_errors(table: dict, results, path, title: str = '') -> None:
    """Error per frame and per keypoint (PNG at ``path``, written to a temporary name first)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    per_frame = np.array(table['per_frame_mm'], dtype=float)
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4), gridspec_kw={'width_ratios': [3, 2]})
    a.plot(per_frame, lw=1)
    for f, r in enumerate(results):
        if r.reinitialised:
            a.axvline(f, color='r', lw=0.6, alpha=0.6)
    a.axhline(50.0, color='k', ls='--', lw=0.6)
    a.set_xlabel('frame')
    a.set_ylabel('mean keypoint error (mm)')
    a.set_title(f'{title} MPJPE {table["mpjpe_mm"]:.1f} mm, PCK50 {table["pck50"]:.2f} '
                '(red: re-initialised)')
    names = list(table['per_keypoint_mm'])
    b.barh(names, [table['per_keypoint_mm'][n] for n in names])
    b.invert_yaxis()
    b.set_xlabel('mean error (mm)')
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=80)


def _parse_set(items) -> dict:
    out = {}
    for item in items:
        if '=' not in item:
            raise ValueError(f'--set expects NAME=VALUE, got {item!r}')
        name, value = item.split('=', 1)
        out[name] = yaml.safe_load(value)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='occ-mocap devloop', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('seq_dir', type=Path)
    ap.add_argument('--drop-camera', type=int, default=None)
    ap.add_argument('--frames', type=int, default=None)
    ap.add_argument('--silhouettes', action='store_true',
                    help='fuse the true silhouettes instead of the colour images')
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='tracker parameter override (repeatable)')
    ap.add_argument('--fusion', choices=FUSIONS, default='full',
                    help='full grid of the box (default), the box coarse to fine, or the grid '
                         'that follows the person (the fusion node default)')
    ap.add_argument('--grid-min', type=float, nargs=3, default=tuple(DEFAULT_GRID.min_xyz),
                    metavar=('X', 'Y', 'Z'), help='box min corner, m (default %(default)s)')
    ap.add_argument('--grid-max', type=float, nargs=3, default=tuple(DEFAULT_GRID.max_xyz),
                    metavar=('X', 'Y', 'Z'), help='box max corner, m (default %(default)s)')
    ap.add_argument('--props', type=Path, default=None, metavar='YAML',
                    help='static props the fusion knows (occ_fusion.props: boxes, world m); '
                         'occ-synth --set chair=true writes SEQ/props.yaml')
    ap.add_argument('--cache', default='/tmp/blob_tracker_cache')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--plot', type=Path, default=None, help='write the error plot (PNG) here')
    ap.add_argument('--seeds', type=int, default=1,
                    help='also track with the N-1 CCD seeds after tracker.ccd_seed (0 unless '
                         "--set) and report the MPJPE's spread over the N (default 1: one run)")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f'--seeds must be >= 1, got {args.seeds}')
    params = TrackerParams.from_dict(_parse_set(args.set))
    grid = GridSpec(args.grid_min, args.grid_max, DEFAULT_GRID.voxel_size)
    try:
        props = Props.load(args.props) if args.props is not None else None
    except ValueError as e:
        ap.error(str(e))
    t0 = time.perf_counter()
    frames, seq = fused_frames(args.seq_dir, grid=grid, drop_camera=args.drop_camera,
                               cache_dir=args.cache, frames=args.frames,
                               silhouettes=args.silhouettes,
                               progress=None if args.json else
                               lambda m: print(m, file=sys.stderr, end='\r'),
                               fusion_kind=args.fusion, props=props)
    t_fuse = time.perf_counter() - t0
    truth = read_trc(seq.ground_truth_path).in_metres()[:len(frames)]
    # the cameras the grid was fused from: the tracker renders their silhouettes
    cameras = [c for i, c in enumerate(seq.cameras) if i != args.drop_camera]
    kps, results, tracker = run_tracker(frames, params, seq.fps or 25.0, cameras)
    table = mpjpe_table(kps, truth)
    table['smoothed'] = smoothed_table(kps, truth)
    table.update(arm_chain_table(tracker, truth))
    table['timing'] = timing_table(results)
    table['reinitialisations'] = int(sum(r.reinitialised for r in results))
    table['fit_quality_min'] = float(min(r.fit_quality for r in results))
    table['silhouette_cameras'] = len(cameras)    # the arm check's (arm_silhouette_weight)
    table['fuse_or_cache_s'] = t_fuse
    if args.seeds > 1:
        table['seeds'] = seed_spread(frames, truth, params, seq.fps or 25.0, args.seeds, table,
                                     cameras)
    if args.plot is not None:
        plot_errors(table, results, args.plot, title=Path(args.seq_dir).name)
    if args.json:
        print(json.dumps(table))
        return 0
    print(f'{args.seq_dir}: {table["frames"]} frames, lost {table["lost_frames"]}, '
          f're-initialisations {table["reinitialisations"]}')
    print(f'MPJPE {table["mpjpe_mm"]:.1f} mm (median {table["median_mm"]:.1f}), '
          f'PCK50 {table["pck50"]:.3f}, PCK100 {table["pck100"]:.3f}')
    print(f'PA-MPJPE {table["pa_mpjpe_mm"]} mm, bone lengths {table["bone_length_error_mm"]} '
          f'mm off, jitter {table["jitter_mm"]} mm (truth {table["jitter_truth_mm"]}), lag '
          f'{table["lag_frames"]} frames, debiased MPJPE {table["debiased_mpjpe_mm"]} mm')
    sm = table['smoothed']
    print(f'offline smoothed ({sm["window"]} frames, centred): MPJPE {sm["mpjpe_mm"]:.1f} mm, '
          f'jitter {sm["jitter_ratio"]} x the truth, lag {sm["lag_frames"]} frames')
    if 'seeds' in table:
        sd = table['seeds']
        print(f'over {sd["count"]} CCD seeds: MPJPE mean {sd["mean_mm"]:.1f} mm, sd '
              f'{sd["sd_mm"]:.1f}, {sd["min_mm"]:.1f} .. {sd["max_mm"]:.1f}')
    if 'arm_chain_mm' in table:
        print(f'arm (shoulder to wrist) {table["arm_chain_mm"]:.0f} mm, ground truth '
              f'{table["arm_chain_truth_mm"]:.0f} mm')
    for k, v in table['per_keypoint_mm'].items():
        bias = ' '.join(f'{c:+6.1f}' for c in table['per_keypoint_bias_mm'][k] if c is not None)
        print(f'  {k:12s} {v:6.1f} mm   bias (x fwd, y left, z up) {bias}')
    for k, v in table['timing'].items():
        print(f'  {k:10s} {v:6.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
