"""``occ-mocap smooth OUT_DIR``: zero-lag smoothed copies of a finished run's motion files.

The tracker's published pose is causal (``/joint_states`` goes out as each frame is fitted), and
its jitter is 2.4-4.9 times the truth's on the test sequences. Offline, a centred mean over a
few frames has no lag and takes most of it away (:mod:`occ_tools.keypoint_smoothing`; window 5,
chosen on the tuning sequences of issue 10: the test sequences' jitter 0.8-1.3 times the
truth's, MPJPE 2.6 mm lower on their mean). ``occ-mocap eval --smooth`` measures that against a
ground truth; this command writes it for a run that has none, beside the run's own files:

- ``keypoints_smoothed.trc`` (in the axes ``summary.json`` says ``keypoints.trc`` has),
  ``keypoints_smoothed.csv`` and ``keypoints_smoothed.c3d``: :func:`smooth_centred` of the
  keypoints of ``keypoints.csv``;
- ``skeleton_smoothed.bvh``: :func:`smooth_poses` of the poses of ``/joint_states`` in
  ``output.mcap``, on the subject model of ``/skeleton/model`` (the last one published, as
  ``skeleton.bvh``).

A frame without a pose ends a run of frames; the window shrinks symmetrically at the ends of
every run. Every file is written whole (a temporary name, then renamed). ``occ-mocap run
--smooth N`` does the same before the run's folder is moved into place.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from occ_msgs_py import topics
from occ_tools.keypoint_smoothing import DEFAULT_WINDOW, check_window, smooth_centred, smooth_poses

#: The files :func:`smooth_run` writes, in ``OUT_DIR``.
SMOOTHED_FILES = ('keypoints_smoothed.trc', 'keypoints_smoothed.csv', 'keypoints_smoothed.c3d',
                  'skeleton_smoothed.bvh')


def _frames(out_dir: Path) -> list[dict]:
    from occ_tools.pipeline.outputs import read_frames_csv

    path = out_dir / 'frames.csv'
    if not path.is_file():
        raise ValueError(f'{path} not found (is {out_dir} an occ-mocap run output?)')
    rows = read_frames_csv(path)
    if not rows:
        raise ValueError(f'{path}: no frames')
    if 'stamp_ns' not in rows[0]:
        raise ValueError(f'{path}: no stamp_ns column (a run older than the column)')
    try:
        return [{'frame': int(r['frame']), 'stamp_ns': int(r['stamp_ns']),
                 'time_s': float(r['time_s']), 'has_pose': r.get('has_pose') == '1'}
                for r in rows]
    except ValueError:
        raise ValueError(f'{path}: a frame, stamp_ns or time_s field is not a number') from None


def _poses(out_dir: Path, stamps):
    """(model, [Pose or None per stamp]) from ``output.mcap``; (None, None) without a model or
    a pose in it."""
    import yaml
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from blob_tracker.joint_state import joint_state_to_pose
    from occ_tools.bagio import message_class
    from skeleton_ik.model import model_from_dict

    path = out_dir / 'output.mcap'
    if not path.is_file():
        raise ValueError(f'{path} not found (is {out_dir} an occ-mocap run output?)')
    joint_cls = message_class('sensor_msgs/msg/JointState')
    string_cls = message_class('std_msgs/msg/String')
    model_yaml, states = None, {}
    try:
        with open(path, 'rb') as f:
            for _schema, channel, message in make_reader(f).iter_messages(
                    topics=[topics.JOINT_STATES_TOPIC, topics.SKELETON_MODEL_TOPIC]):
                if channel.topic == topics.SKELETON_MODEL_TOPIC:
                    model_yaml = deserialize_message(message.data, string_cls).data
                    continue
                msg = deserialize_message(message.data, joint_cls)
                if len(msg.position):
                    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(
                        msg.header.stamp.nanosec)
                    states[stamp] = (list(msg.name), list(msg.position))
    except Exception as exc:   # noqa: BLE001 - the mcap library's failures are a bad file here
        raise ValueError(f'{path}: cannot read ({type(exc).__name__}: {exc})') from None
    if model_yaml is None or not states:
        return None, None
    model = model_from_dict(yaml.safe_load(model_yaml),
                            source=f'{path} {topics.SKELETON_MODEL_TOPIC}')
    return model, [joint_state_to_pose(*states[s], model) if s in states else None
                   for s in stamps]


def smooth_run(out_dir, window: int = DEFAULT_WINDOW, log=None) -> dict:
    """Write :data:`SMOOTHED_FILES` into ``out_dir`` (module docstring); returns ``{'window',
    'frames', 'frames_with_pose', 'files'}`` (the paths written). ``ValueError`` naming the
    file or the window for bad input, before anything is written."""
    from occ_tools.evaluate import trc_axes
    from occ_tools.pipeline.outputs import frame_period_s, write_c3d, write_keypoints_csv
    from occ_tools.runio import run_keypoints
    from occ_tools.trc import write_trc, zup_to_yup
    from skeleton_ik.bvh_export import write_skeleton_bvh

    out_dir = Path(out_dir)
    window = check_window(window, '--window')
    rows = _frames(out_dir)
    stamps = [r['stamp_ns'] for r in rows]
    by_stamp = run_keypoints(out_dir)
    n_kp = len(topics.KEYPOINT_NAMES)
    positions = np.full((len(rows), n_kp, 3), np.nan)
    for k, r in enumerate(rows):
        if r['has_pose'] and r['stamp_ns'] in by_stamp:
            positions[k] = by_stamp[r['stamp_ns']]
    model, poses = _poses(out_dir, stamps)
    smoothed = smooth_centred(positions, window)
    smoothed_poses = smooth_poses(poses, window) if poses is not None else None
    rate = 1.0 / frame_period_s(stamps)
    written = []
    path = out_dir / 'keypoints_smoothed.trc'
    write_trc(path, zup_to_yup(smoothed) if trc_axes(out_dir) == 'yup' else smoothed,
              topics.KEYPOINT_NAMES, data_rate=rate, times=[r['time_s'] for r in rows])
    written.append(path)
    path = out_dir / 'keypoints_smoothed.csv'
    write_keypoints_csv(path, [{**r, 'keypoints': kp} for r, kp in zip(rows, smoothed,
                                                                       strict=True)])
    written.append(path)
    written.append(write_c3d(out_dir / 'keypoints_smoothed.c3d', smoothed,
                             topics.KEYPOINT_NAMES, rate))
    if smoothed_poses is not None:
        written.append(write_skeleton_bvh(out_dir / 'skeleton_smoothed.bvh', model,
                                          smoothed_poses, rate))
    elif log is not None:
        log(f'no pose or no skeleton model in {out_dir / "output.mcap"}: '
            'skeleton_smoothed.bvh not written')
    return {'window': window, 'frames': len(rows),
            'frames_with_pose': int(np.all(np.isfinite(positions), axis=(1, 2)).sum()),
            'files': [str(p) for p in written]}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='occ-mocap smooth',
        description="Zero-lag smoothed copies of a finished run's motion files: "
                    'keypoints_smoothed.trc/.csv/.c3d (a centred mean of each keypoint) and '
                    "skeleton_smoothed.bvh (of each joint angle, the root's translation and "
                    'rotation), beside the originals. Offline only: the window looks ahead.')
    p.add_argument('out_dir', type=Path, help='the --out of occ-mocap run')
    p.add_argument('--window', type=int, default=DEFAULT_WINDOW, metavar='FRAMES',
                   help=f'odd number of frames the mean is taken over (default '
                        f'{DEFAULT_WINDOW}, chosen at 25-30 fps; 1 copies the files)')
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)

    def log(msg):
        print(f'occ-mocap smooth: {msg}', file=sys.stderr)

    try:
        result = smooth_run(args.out_dir, args.window, log=log)
    except ValueError as exc:
        print(f'occ-mocap smooth: error: {exc}', file=sys.stderr)
        return 2
    print(f'{result["frames_with_pose"]}/{result["frames"]} frames with a pose smoothed over '
          f'{result["window"]} frames: ' + ', '.join(Path(f).name for f in result['files']))
    return 0


if __name__ == '__main__':
    sys.exit(main())
