"""``python -m occ_tools.tune SEQ_DIR [SEQ_DIR ...]``: the measurement behind the defaults.

Sweeps the background sigma floor (Y and U, V), the sensor-model parameters of eqs. 3-6
(``P_D``, ``P_FA``, ``p_S`` with ``p_R`` fixed: ``p_R`` only adds to the false alarms of eq. 4,
so sweeping ``P_FA`` covers it), the window ``k`` and the voxel prior, and the visual hull's
threshold on the same background models; scores each setting by the mean 3D IoU (threshold 0.5)
over the frames of every sequence given, and prints the best settings, the per-sequence IoU and
the ideal visual hull for scale. The defaults in :class:`occ_fusion.fusion.FusionParams`,
:data:`occ_fusion.background.DEFAULT_SIGMA_FLOOR` and
:data:`occ_fusion.visual_hull.DEFAULT_THRESHOLD` are its winners on the synthetic clean and hard
sequences (see the README for the command and the table).

``--shadow`` sweeps instead the shadow-tolerant background term (beyond the paper, see
:mod:`occ_fusion.fusion`): ``shadow_height`` (0 = the paper's eq. 8 everywhere), the brightness
range ``[shadow_alpha_min, shadow_alpha_max]`` and the Y sigma floor, the sensor model at its
defaults; that is the measurement behind those three defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys

import numba
import numpy as np

from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.visual_hull import VisualHull
from occ_tools.bench.fusion import DEFAULT_MAX, DEFAULT_MIN, BenchData, iou

FLOORS_Y = (4.0, 6.0, 10.0, 16.0, 24.0)
FLOORS_UV = (3.0, 4.0, 6.0)
P_D = (0.9, 0.99)
P_FA = (0.05, 0.2)
P_S = (0.5, 0.9)
K = (1, 3)
PRIOR = (1e-3, 1e-2, 0.1)
P_R = 0.05
VH_THRESHOLDS = (9.0, 16.0, 25.0)
SHADOW_HEIGHTS = (0.0, 0.06, 0.1, 0.14, 0.2)
SHADOW_ALPHA_MIN = (0.4, 0.5, 0.6, 0.7)
SHADOW_ALPHA_MAX = (1.1, 1.2)
SHADOW_FLOORS_Y = (4.0, 6.0, 10.0)


def _fusion_scores(datasets, per_seq_bg, params) -> list[float]:
    """Mean IoU at threshold 0.5 per sequence of a fusion with ``params``."""
    scores = []
    for d, bgs in zip(datasets, per_seq_bg, strict=True):
        fusion = OccupancyFusion(d.cameras, d.grid, params, lookup=d.lookup)
        for i, bg in enumerate(bgs):
            fusion.set_background(i, bg)
        scores.append(float(np.mean([iou(fusion.fuse(ims) > 0.5, t)
                                     for ims, t in zip(d.images, d.truth, strict=True)])))
    return scores


def sweep_shadow(datasets: list[BenchData], base: FusionParams | None = None) -> list[dict]:
    """Mean IoU per sequence for each shadow setting x Y floor (U, V floor 3), best first."""
    base = base if base is not None else FusionParams()
    rows = []
    for fy in SHADOW_FLOORS_Y:
        floor = (fy, 3.0, 3.0)
        per_seq_bg = [[b.with_floor(floor) for b in d.raw_backgrounds] for d in datasets]
        for h, lo, hi in itertools.product(SHADOW_HEIGHTS, SHADOW_ALPHA_MIN, SHADOW_ALPHA_MAX):
            if h == 0.0 and (lo, hi) != (SHADOW_ALPHA_MIN[0], SHADOW_ALPHA_MAX[0]):
                continue   # the range is unused without shadow layers
            params = dataclasses.replace(base, shadow_height=h, shadow_alpha_min=lo,
                                         shadow_alpha_max=hi)
            scores = _fusion_scores(datasets, per_seq_bg, params)
            rows.append({'sigma_floor': floor, 'params': params.to_dict(), 'iou': scores})
    rows.sort(key=lambda r: -float(np.mean(r['iou'])))
    return rows


def sweep(datasets: list[BenchData], floors_y=FLOORS_Y, floors_uv=FLOORS_UV) -> dict:
    """Mean IoU per sequence for every setting; returns {'fusion': [...], 'visual_hull': [...]}."""
    fusion_rows, hull_rows = [], []
    for fy, fuv in itertools.product(floors_y, floors_uv):
        floor = (fy, fuv, fuv)
        per_seq_bg = [[b.with_floor(floor) for b in d.raw_backgrounds] for d in datasets]
        for th in VH_THRESHOLDS:
            scores = []
            for d, bgs in zip(datasets, per_seq_bg, strict=True):
                hull = VisualHull(d.cameras, d.grid, th, lookup=d.lookup)
                for i, bg in enumerate(bgs):
                    hull.set_background(i, bg)
                scores.append(float(np.mean([iou(hull.from_images(ims), t)
                                             for ims, t in zip(d.images, d.truth, strict=True)])))
            hull_rows.append({'sigma_floor': floor, 'threshold': th, 'iou': scores})
        for pd, pfa, ps, k, prior in itertools.product(P_D, P_FA, P_S, K, PRIOR):
            try:
                params = FusionParams(P_D=pd, P_FA=pfa, p_S=ps, p_R=P_R, k=k, prior=prior)
            except ValueError:
                continue
            scores = _fusion_scores(datasets, per_seq_bg, params)
            fusion_rows.append({'sigma_floor': floor, 'params': params.to_dict(), 'iou': scores})
    for rows in (fusion_rows, hull_rows):
        rows.sort(key=lambda r: -float(np.mean(r['iou'])))
    return {'fusion': fusion_rows, 'visual_hull': hull_rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m occ_tools.tune',
                                description=__doc__.split('\n')[0])
    p.add_argument('seq_dirs', nargs='+', metavar='SEQ_DIR')
    p.add_argument('--voxel', type=float, default=0.02)
    p.add_argument('--frames', type=int, default=3)
    p.add_argument('--top', type=int, default=10)
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--json', metavar='FILE', help='also write every row to FILE')
    p.add_argument('--shadow', action='store_true',
                   help='sweep the shadow-tolerant term instead of the sensor model')
    args = p.parse_args(argv)
    numba.set_num_threads(max(1, min(args.threads, numba.config.NUMBA_NUM_THREADS)))
    grid = GridSpec(DEFAULT_MIN, DEFAULT_MAX, args.voxel)
    try:
        datasets = [BenchData(s, grid, args.frames) for s in args.seq_dirs]
    except (ValueError, FileNotFoundError) as exc:
        print(f'tune: {exc}', file=sys.stderr)
        return 2
    for d in datasets:
        ideal = []
        for sils, t in zip(d.silhouettes, d.truth, strict=True):
            hull = VisualHull(d.cameras, d.grid, lookup=d.lookup)
            ideal.append(iou(hull.carve([s > 0 for s in sils]), t))
        print(f'{d.seq_dir}: ideal visual hull IoU {np.mean(ideal):.3f}')
    if args.shadow:
        rows = sweep_shadow(datasets)
        print(f'shadow term, best {args.top} of {len(rows)} (mean IoU; per sequence)')
        for r in rows[:args.top] + [r for r in rows if r['params']['shadow_height'] == 0.0]:
            q = r['params']
            print(f"  {np.mean(r['iou']):.3f} {[round(x, 3) for x in r['iou']]} "
                  f"floor {r['sigma_floor']} shadow_height {q['shadow_height']} alpha "
                  f"[{q['shadow_alpha_min']}, {q['shadow_alpha_max']}]")
        if args.json:
            with open(args.json, 'w') as fh:
                json.dump(rows, fh)
        return 0
    result = sweep(datasets)
    names = ' '.join(f'{str(s)[-18:]:>18}' for s in args.seq_dirs)
    print(f'fusion, best {args.top} (mean IoU; per sequence {names})')
    for r in result['fusion'][:args.top]:
        q = r['params']
        print(f"  {np.mean(r['iou']):.3f} {[round(x, 3) for x in r['iou']]} "
              f"floor {r['sigma_floor']} P_D {q['P_D']} P_FA {q['P_FA']} p_S {q['p_S']} "
              f"p_R {q['p_R']} k {q['k']} "
              f"prior {q['prior']}")
    print(f'visual hull, best {args.top}')
    for r in result['visual_hull'][:args.top]:
        print(f"  {np.mean(r['iou']):.3f} {[round(x, 3) for x in r['iou']]} floor "
              f"{r['sigma_floor']} threshold {r['threshold']}")
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(result, fh)
    return 0


if __name__ == '__main__':
    sys.exit(main())
