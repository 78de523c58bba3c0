"""What ``occ-mocap run`` writes into ``OUT_DIR`` from the recorded outputs.

``keypoints.trc`` (the 15 keypoints per capture frame, m; ``NaN`` where there was no pose; world
axes, z up, or with ``trc_axes='yup'`` OpenSim's y up, :func:`occ_tools.trc.zup_to_yup`),
``keypoints.csv`` (the same keypoints, one row per frame, world z up: ``frame, time_s,
stamp_ns, has_pose, pelvis_x, pelvis_y, pelvis_z, ...``, ``NaN`` when missing),
``keypoints.c3d`` (C3D through ezc3d, the format of biomechanics tools: POINT data in metres,
world z up, at the frame rate, NaN where missing), ``frames.csv`` (per frame: stamp, tracker
state, fit quality, latency), ``skeleton.bvh`` (the tracked skeleton for Blender,
:mod:`skeleton_ik.bvh_export`) and ``summary.json`` (see :mod:`occ_tools.pipeline.run` for its
keys). Pure functions of an :class:`~occ_tools.pipeline.recorder.OutputRecorder`'s tables: no
graph needed.
"""

from __future__ import annotations

import collections
import csv
import io
import json
import sys
from pathlib import Path

import numpy as np

from occ_msgs_py import topics
from occ_msgs_py.fileio import write_text_atomic


def log(msg: str) -> None:
    print(f'occ-mocap run: {msg}', file=sys.stderr, flush=True)


def percentile(values, q: float) -> float | None:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    return None if v.size == 0 else float(np.percentile(v, q))


def stage_statistics(diagnostics: dict, prefix: str) -> dict:
    """``{prefix.stage: {mean, p50, p95, n}}`` of every ``<stage>_ms`` value, ms."""
    series = collections.defaultdict(list)
    for values in diagnostics.values():
        for key, value in values.items():
            if not key.endswith('_ms'):
                continue
            try:
                series[key[:-3].replace('/', '.')].append(float(value))
            except ValueError:
                continue
    out = {}
    for stage, vals in sorted(series.items()):
        v = np.asarray(vals)
        out[f'{prefix}.{stage}'] = {'mean': round(float(v.mean()), 3),
                                    'p50': round(float(np.percentile(v, 50)), 3),
                                    'p95': round(float(np.percentile(v, 95)), 3),
                                    'n': int(v.size)}
    return out


def frame_table(stamps, recorder) -> list[dict]:
    """One row per capture frame: state, fit quality, pose?, latency (ms), keypoints."""
    rows = []
    nan = np.full((len(topics.KEYPOINT_NAMES), 3), np.nan)
    for i, s in enumerate(stamps):
        diag = recorder.tracker_diag.get(s, {})
        joint = recorder.joint_wall_ns.get(s)
        entry = recorder.clock_wall_ns.get(s)
        latency = (joint - entry) / 1e6 if joint is not None and entry is not None else None
        has_pose = bool(recorder.joint_has_pose.get(s, False))
        kp = recorder.keypoints.get(s, nan) if has_pose else nan
        try:
            fit = float(diag.get('fit_quality', 'nan'))
        except ValueError:
            fit = float('nan')
        rows.append({'frame': i, 'stamp_ns': int(s), 'time_s': (s - stamps[0]) / 1e9,
                     'state': diag.get('state', 'missing' if joint is None else 'unknown'),
                     'fit_quality': fit, 'has_pose': has_pose, 'processed': joint is not None,
                     'latency_ms': latency, 'keypoints': kp})
    return rows


def summarise(stamps, recorder, rows, wall_s: float, pace: dict | None) -> dict:
    latencies = [r['latency_ms'] for r in rows if r['latency_ms'] is not None]
    processed = sum(r['processed'] for r in rows)
    entries = [recorder.clock_wall_ns[s] for s in stamps if s in recorder.clock_wall_ns]
    joints = [recorder.joint_wall_ns[s] for s in stamps if s in recorder.joint_wall_ns]
    span_s = (max(joints) - min(entries)) / 1e9 if joints and entries else float('nan')
    fps = processed / span_s if processed and span_s > 0 else 0.0
    states = collections.Counter(r['state'] for r in rows)

    def r3(x):
        return None if x is None else round(x, 3)

    return {
        'frames_in': len(stamps),
        'frames_processed': processed,
        'frames_out': sum(r['has_pose'] for r in rows),
        'frames_tracking': states.get('tracking', 0),
        'frames_missing': [r['stamp_ns'] for r in rows if not r['processed']],
        'states': dict(states),
        'fps': round(fps, 3),
        'latency_ms_p50': r3(percentile(latencies, 50)),
        'latency_ms_p95': r3(percentile(latencies, 95)),
        'latency_ms_mean': r3(float(np.mean(latencies)) if latencies else None),
        'latency_ms_max': r3(float(np.max(latencies)) if latencies else None),
        'latency_definition': "wall time from the player's publication of a frame's /clock "
                              'tick (just before its first image) to the publication of its '
                              '/joint_states (DDS source timestamps), queueing behind the '
                              'frames in flight (pacing window) included',
        'stages_ms': {**stage_statistics({s: recorder.tracker_diag[s]
                                          for s in stamps if s in recorder.tracker_diag},
                                         'tracker'),
                      **stage_statistics({s: recorder.fusion_diag[s]
                                          for s in stamps if s in recorder.fusion_diag},
                                         'fusion')},
        'points_per_frame_mean': r3(float(np.mean(list(recorder.points_count.values())))
                                    if recorder.points_count else None),
        'pacing': pace or {},
        'wall_s': round(wall_s, 3),
        'received': dict(recorder.received),
        'drops': drop_counts(recorder),
    }


#: Counters of the nodes' diagnostics that count something lost, by reason.
FUSION_DROP_KEYS = ('rejected_images', 'not_ready_images', 'lost_by_middleware',
                    'sets_too_few_cameras')
TRACKER_DROP_KEYS = ('bad_inputs', 'grids_too_few_cameras')


def drop_counts(recorder) -> dict:
    """``{'fusion': {reason: n}, 'tracker': {reason: n}}``: every drop the nodes counted, by
    reason, from their last diagnostics (the counters are cumulative): images rejected,
    overwritten while the node was not ready, lost by the middleware (QoS message-lost
    events), dropped by the synchroniser (``sync_drops_<reason>``), frame sets with too few
    cameras; clouds the tracker could not read."""
    def last(diags):
        return diags[max(diags)] if diags else {}

    fusion, tracker = last(recorder.fusion_diag), last(recorder.tracker_diag)

    def counts(values, keys):
        out = {}
        for key, value in values.items():
            if key in keys or key.startswith('sync_drops_'):
                try:
                    out[key] = int(value)
                except ValueError:
                    continue
        return out

    return {'fusion': counts(fusion, FUSION_DROP_KEYS), 'tracker': counts(tracker,
                                                                          TRACKER_DROP_KEYS)}


def write_frames_csv(path: Path, rows) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(['frame', 'stamp_ns', 'time_s', 'state', 'fit_quality', 'has_pose',
                'latency_ms'])
    for r in rows:
        w.writerow([r['frame'], r['stamp_ns'], f'{r["time_s"]:.6f}', r['state'],
                    '' if not np.isfinite(r['fit_quality']) else f'{r["fit_quality"]:.4f}',
                    int(r['has_pose']),
                    '' if r['latency_ms'] is None else f'{r["latency_ms"]:.3f}'])
    write_text_atomic(path, buf.getvalue())


def read_frames_csv(path: Path) -> list[dict]:
    """Rows of ``frames.csv``; ``ValueError`` naming the file for a malformed one."""
    try:
        with open(path, newline='') as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise ValueError(f'{path}: cannot read ({exc})') from None
    need = {'frame', 'time_s', 'state'}
    if rows and not need <= set(rows[0]):
        raise ValueError(f'{path}: needs columns {sorted(need)}, has {sorted(rows[0])}')
    return rows


def write_skeleton_motion(path: Path, stamps, recorder, fps: float) -> Path | None:
    """The tracked skeleton as BVH (for Blender), rebuilt from the recorded /joint_states with
    the subject model the tracker published on /skeleton/model. Frames without a pose hold the
    previous one (BVH has no missing frames; frames.csv says which they are)."""
    import yaml

    from blob_tracker.joint_state import joint_state_to_pose
    from skeleton_ik.bvh_export import write_skeleton_bvh
    from skeleton_ik.model import model_from_dict

    if recorder.model_yaml is None or not any(recorder.joint_has_pose.values()):
        log(f'no pose (or no skeleton model on {topics.SKELETON_MODEL_TOPIC}) received: '
            f'{path.name} not written')
        return None
    model = model_from_dict(yaml.safe_load(recorder.model_yaml), source='/skeleton/model')
    poses = []
    for s in stamps:
        names, positions = recorder.joint_states.get(s, ([], []))
        poses.append(joint_state_to_pose(names, positions, model) if positions else None)
    return write_skeleton_bvh(path, model, poses, fps)


def write_keypoints_csv(path: Path, rows, names=topics.KEYPOINT_NAMES) -> None:
    """One row per frame: ``frame, time_s, stamp_ns, has_pose`` and ``<name>_x/_y/_z`` (m,
    world, z up) for every keypoint; ``NaN`` where there is none (pandas and numpy read it)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(['frame', 'time_s', 'stamp_ns', 'has_pose']
               + [f'{n}_{a}' for n in names for a in 'xyz'])
    for r in rows:
        kp = np.asarray(r['keypoints'], dtype=np.float64).reshape(-1)
        w.writerow([r['frame'], f'{r["time_s"]:.6f}', r['stamp_ns'], int(r['has_pose'])]
                   + ['NaN' if not np.isfinite(v) else f'{v:.6f}' for v in kp])
    write_text_atomic(path, buf.getvalue())


def write_c3d(path: Path, positions, names, rate: float) -> Path:
    """Marker trajectories as C3D (ezc3d): ``positions`` (frames, markers, 3) in metres;
    NaN stays NaN (a missing marker). Written to a temporary name, then renamed."""
    import os

    import ezc3d

    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(names):
        raise ValueError(f'positions must have shape (frames, {len(names)}, 3), got {pos.shape}')
    c3d = ezc3d.c3d()
    c3d['parameters']['POINT']['RATE']['value'] = [float(rate)]
    c3d['parameters']['POINT']['LABELS']['value'] = tuple(str(n) for n in names)
    c3d['parameters']['POINT']['UNITS']['value'] = ['m']
    points = np.ones((4, pos.shape[1], pos.shape[0]))
    points[:3] = pos.transpose(2, 1, 0)
    c3d['data']['points'] = points
    tmp = path.with_name(path.stem + '.part.c3d')
    try:
        c3d.write(str(tmp))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def frame_period_s(stamps) -> float:
    """The frame period of a run, s: the median step of its stamps (ns); 1/25 s for one
    frame."""
    return float(np.median(np.diff(stamps))) / 1e9 if len(stamps) > 1 else 1.0 / 25


def write_outputs(out_dir: Path, stamps, recorder, wall_s: float, pace,
                  source: dict | None = None, trc_axes: str = 'zup',
                  extra: dict | None = None) -> dict:
    from occ_tools.trc import TRC_AXES, write_trc, zup_to_yup

    if trc_axes not in TRC_AXES:
        raise ValueError(f'--trc-axes must be one of {", ".join(TRC_AXES)}, got {trc_axes!r}')
    rows = frame_table(stamps, recorder)
    positions = np.stack([r['keypoints'] for r in rows]) if rows else np.zeros((0, 15, 3))
    period = frame_period_s(stamps)
    write_trc(out_dir / 'keypoints.trc',
              zup_to_yup(positions) if trc_axes == 'yup' else positions,
              topics.KEYPOINT_NAMES, data_rate=1.0 / period, times=[r['time_s'] for r in rows])
    write_keypoints_csv(out_dir / 'keypoints.csv', rows)
    write_c3d(out_dir / 'keypoints.c3d', positions, topics.KEYPOINT_NAMES, 1.0 / period)
    write_frames_csv(out_dir / 'frames.csv', rows)
    write_skeleton_motion(out_dir / 'skeleton.bvh', stamps, recorder, 1.0 / period)
    summary = summarise(stamps, recorder, rows, wall_s, pace)
    summary.update(extra or {})
    if source:
        summary['source'] = source
    summary['trc_axes'] = trc_axes
    write_text_atomic(out_dir / 'summary.json', json.dumps(summary, indent=2) + '\n')
    return summary
