"""``occ-mocap run`` (the whole pipeline on a bag) and ``occ-mocap eval`` (against ground truth).

``occ-mocap run BAG_DIR --out OUT_DIR [--params FILE] [--timeout S] [--pace-timeout S]``
    1. starts ``occ-fusion`` and ``blob-tracker`` as processes through their console scripts
       (beside this Python), both with ``--ros-args --params-file FILE`` (default: the
       repository's ``config/occ_mocap.yaml`` when there is one), their logs in
       ``OUT_DIR/logs/``;
    2. records every output topic in this process (:class:`~blob_tracker.recorder.
       OutputRecorder`, raw subscriptions) into ``OUT_DIR/output.mcap``;
    3. once the tracker listens, runs ``occ-replay play BAG_DIR --fast --reliable --pace-topic
       /joint_states``: after each capture frame the player waits for that frame's joint states,
       so the player never outruns the pipeline and no frame is dropped for speed;
    4. waits for the last frame's output, stops the nodes (SIGINT, then waits), and writes
       ``OUT_DIR/keypoints.trc`` (the 15 keypoints per capture frame, m, one row per capture
       frame of the bag, empty fields where there was no pose), ``OUT_DIR/frames.csv`` (per
       frame: stamp, tracker state, fit quality, latency), ``OUT_DIR/skeleton.bvh`` (the tracked
       skeleton for Blender, :mod:`skeleton_ik.bvh_export`) and ``OUT_DIR/summary.json``.
    Progress goes to stderr. A node that dies is an error showing its last log lines. Every
    process runs with the Fast DDS profile :data:`occ_msgs_py.dds.FASTDDS_PROFILE` (large
    shared-memory segments, so best-effort full-size images are not lost; ``--no-dds-profile``
    to skip), and
    the fusion node gets background models learned from the bag (:func:`learn_backgrounds`).

``summary.json``
    ``frames_in`` (capture frames in the bag), ``frames_processed`` (frames whose
    ``/joint_states`` arrived, with or without a pose), ``frames_out`` (frames with a pose),
    ``frames_tracking`` (state 'tracking'), ``frames_missing`` (stamps of frames with no
    output at all), ``fps`` (``frames_processed`` over the wall time from the first frame
    entering the pipeline to the last joint states), ``latency_ms_p50`` / ``_p95`` / ``_mean``
    / ``_max``, ``stages_ms`` (mean / p50 / p95 of every ``*_ms`` diagnostics value of the
    tracker and the fusion node: ``tracker.em``, ``tracker.total``, ``fusion.<...>``), the player's
    pacing counts and the run's wall time.

Latency
    From the moment a frame enters the pipeline to the moment the tracker publishes its
    ``/joint_states``, on the machine's wall clock (DDS source timestamps of the two messages,
    see :mod:`blob_tracker.recorder`): the entry moment is the player's ``/clock`` tick for the
    frame's stamp, which it publishes just before the frame's first image. It covers image
    transport, synchronisation, fusion, cloud transport and tracking, and, with
    ``--pace-window 2`` (the default), the wait behind the frame before it in the pipeline
    (``--pace-window 1``: one frame in flight, no queueing).

``occ-mocap eval OUT_DIR SEQ_DIR [--json] [--plot FILE]``
    Compares ``OUT_DIR/keypoints.trc`` with ``SEQ_DIR/ground_truth.trc`` frame by frame (row
    ``i`` = frame ``i``, checked by time; definitions in :mod:`blob_tracker.evaluate`), the
    tracker state per frame from ``OUT_DIR/frames.csv`` when present. Prints a table, or with
    ``--json`` one JSON object (``mpjpe_mm``, ``pck50``, ``pck100``, ``lost_frames``,
    ``frames``, ``per_keypoint_mm``, ...); writes ``OUT_DIR/eval.png`` (error per frame and per
    keypoint) and ``OUT_DIR/eval.json``.
"""

from __future__ import annotations

import argparse
import collections
import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from occ_msgs_py import topics
from occ_msgs_py.dds import PROFILE_ENV, write_profile
from occ_msgs_py.fileio import write_text_atomic

BIN = Path(sys.executable).parent
REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'occ_mocap.yaml'
NODE_COMMANDS = ('occ-fusion', 'blob-tracker')
LOG_TAIL_LINES = 25




class RunError(RuntimeError):
    """The offline run could not complete; the message says why."""


def log(msg: str) -> None:
    print(f'occ-mocap run: {msg}', file=sys.stderr, flush=True)


# -- bag frames -----------------------------------------------------------------------------------
def bag_frame_stamps(bag_dir) -> tuple[list[int], str]:
    """Capture-frame stamps (ns, sorted) of a bag and the image topic they come from.

    The frames are the stamps of the first camera's ``image_raw`` topic (background frames
    excluded); ``ValueError`` when the bag has none.
    """
    from occ_msgs_py.bagio import bag_info, read_raw

    info = bag_info(bag_dir)
    image_topics = sorted(t.name for t in info.topics
                          if t.msgtype == 'sensor_msgs/msg/Image' and t.name.endswith('/image_raw')
                          and '/background/' not in t.name)
    if not image_topics:
        raise ValueError(f'{bag_dir}: no capture image topic (/camN/image_raw) in the bag')
    first = image_topics[0]
    stamps = sorted({t for _topic, _type, t, _data in read_raw(bag_dir, topics=[first])})
    if not stamps:
        raise ValueError(f'{bag_dir}: {first} holds no message')
    return stamps, first


# -- processes ------------------------------------------------------------------------------------
class ManagedProcess:
    """A child process whose stdout and stderr go to a log file; ``tail()`` reads it back."""

    def __init__(self, name: str, cmd: list[str], log_path: Path, env: dict):
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, 'w')
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     text=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, lines: int = LOG_TAIL_LINES) -> str:
        self._log.flush()
        try:
            text = self.log_path.read_text(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(text[-lines:])

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait ``timeout`` s, then SIGTERM, then SIGKILL; returns the exit code."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                log(f'{self.name} did not stop on SIGINT within {timeout} s; terminating')
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        self._log.close()
        return self.proc.returncode


def _tool(name: str) -> str:
    path = BIN / name
    if not path.exists():
        raise RunError(f'console script {name} not found beside {sys.executable} '
                       f'(is the package installed in this environment?)')
    return str(path)


def node_command(name: str, params_file: Path | None, overrides=()) -> list[str]:
    """``NAME --ros-args [--params-file FILE] [-p key:=value ...]``."""
    cmd = [_tool(name)]
    if params_file is not None or overrides:
        cmd.append('--ros-args')
    if params_file is not None:
        cmd += ['--params-file', str(params_file)]
    for key, value in overrides:
        cmd += ['-p', f'{key}:={value}']
    return cmd


# -- backgrounds ----------------------------------------------------------------------------------
def learn_backgrounds(bag_dir, params_file, out_dir) -> tuple[Path | None, list[str]]:
    """Learn the fusion node's background models from the bag, before the run.

    The fusion node learns them from the background topics, which it reads best effort; the
    player sends those frames in one burst at start-up, while DDS discovery may still be
    matching its subscriptions, and a lost background frame stalls the node. So the offline run
    learns them here, exactly as the node would (:meth:`BackgroundModel.from_frames` on the
    first ``background_frames`` frames of each camera's background topic, the same
    ``background_sigma_floor``), saves ``OUT_DIR/background/<camera>.npz`` and gives the node
    that directory as ``background_file``.

    Returns the directory (None when the node does not learn a background: silhouette input, a
    ``background_file`` already set, or no background topics in the bag) and the background
    topics of the bag.
    """
    import yaml

    from occ_fusion.background import BackgroundModel
    from occ_fusion.params import NODE_NAME as FUSION_NODE
    from occ_fusion.params import FusionNodeConfig, resolve_cameras
    from occ_msgs_py.bagio import bag_info, read_messages
    from occ_msgs_py.conversions import image_to_rgb

    section = {}
    if params_file is not None:
        data = yaml.safe_load(Path(params_file).read_text()) or {}
        section = dict((data.get(FUSION_NODE) or {}).get('ros__parameters') or {})
    section.pop('fusion', None)
    try:
        config = FusionNodeConfig(**{k: tuple(v) if isinstance(v, list) else v
                                     for k, v in section.items()})
        cameras = resolve_cameras(config)
    except (TypeError, ValueError) as exc:
        raise RunError(f'{params_file}: section {FUSION_NODE}: {exc}') from None
    in_bag = {t.name for t in bag_info(bag_dir).topics}
    bg_topics = [c.background for c in cameras if c.background in in_bag]
    if config.input_mode != 'images' or config.background_file or not bg_topics:
        return None, bg_topics
    missing = [c.background for c in cameras if c.background not in in_bag]
    if missing:
        raise RunError(f'{bag_dir}: no background frames on {", ".join(missing)}')
    frames = {c.background: [] for c in cameras}
    for topic, _t, msg in read_messages(bag_dir, topics=bg_topics):
        if len(frames[topic]) < config.background_frames:
            frames[topic].append(np.array(image_to_rgb(msg)))
    out = Path(out_dir) / 'background'
    out.mkdir(parents=True, exist_ok=True)
    for c in cameras:
        BackgroundModel.from_frames(frames[c.background],
                                    sigma_floor=config.background_sigma_floor
                                    ).save(out / f'{c.name}.npz')
    log(f'learned {len(cameras)} background models from {len(frames[cameras[0].background])} '
        f'frames each -> {out}')
    return out, bg_topics


# -- summary --------------------------------------------------------------------------------------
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
    }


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


def write_outputs(out_dir: Path, stamps, recorder, wall_s: float, pace) -> dict:
    from occ_msgs_py.trc import write_trc

    rows = frame_table(stamps, recorder)
    positions = np.stack([r['keypoints'] for r in rows]) if rows else np.zeros((0, 15, 3))
    period = float(np.median(np.diff(stamps))) / 1e9 if len(stamps) > 1 else 1.0 / 25
    write_trc(out_dir / 'keypoints.trc', positions, topics.KEYPOINT_NAMES,
              data_rate=1.0 / period, times=[r['time_s'] for r in rows])
    write_frames_csv(out_dir / 'frames.csv', rows)
    write_skeleton_motion(out_dir / 'skeleton.bvh', stamps, recorder, 1.0 / period)
    summary = summarise(stamps, recorder, rows, wall_s, pace)
    write_text_atomic(out_dir / 'summary.json', json.dumps(summary, indent=2) + '\n')
    return summary


# -- run ------------------------------------------------------------------------------------------
def _spin_until(executor, predicate, timeout: float, watch=(), period: float = 0.02) -> bool:
    """Spin until ``predicate()`` or ``timeout``; raise RunError when a watched process dies."""
    deadline = time.monotonic() + timeout
    while not predicate():
        for p in watch:
            if not p.alive():
                raise RunError(f'{p.name} exited with code {p.proc.returncode}; its last log '
                               f'lines ({p.log_path}):\n{p.tail()}')
        if time.monotonic() >= deadline:
            return bool(predicate())
        executor.spin_once(timeout_sec=period)
    return True


def run(bag_dir, out_dir, params_file=None, timeout: float = 3600.0, pace_timeout: float = 30.0,
        pace_window: int = 2,
        start_timeout: float = 60.0, record_grid: bool = False, dds_profile: bool = True) -> dict:
    """The offline run (module docstring). Returns the summary; raises RunError.

    ``dds_profile``: run every process with :data:`occ_msgs_py.dds.FASTDDS_PROFILE` (unless the
    environment already names a profile file).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from blob_tracker.recorder import GRID_TOPICS, OUTPUT_TOPICS, McapFile, OutputRecorder

    t_start = time.monotonic()
    bag_dir, out_dir = Path(bag_dir), Path(out_dir)
    try:
        stamps, image_topic = bag_frame_stamps(bag_dir)
    except (FileNotFoundError, ValueError) as exc:
        raise RunError(str(exc)) from None
    if params_file is not None:
        params_file = Path(params_file)
        if not params_file.is_file():
            raise RunError(f'params file {params_file} not found')
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = out_dir / 'logs'
    logs.mkdir(exist_ok=True)
    log(f'{bag_dir}: {len(stamps)} capture frames on {image_topic}; outputs in {out_dir}')
    env = dict(os.environ)
    # The fusion and tracker processes run side by side: numba's parallel loops with a thread per
    # core then wait on each other (measured on the 2-core demo: fusion p50 179 ms with 2
    # threads, 50 ms with 1). One thread each, unless the user says otherwise.
    env.setdefault('NUMBA_NUM_THREADS', '1')
    if dds_profile and PROFILE_ENV not in env:
        profile = logs / 'fastdds_profile.xml'
        write_profile(profile)
        env[PROFILE_ENV] = str(profile)
        # Read when this process's first participant is made: only if none exists yet.
        os.environ.setdefault(PROFILE_ENV, str(profile))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('occ_mocap_recorder', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    mcap = McapFile(out_dir / 'output.mcap')
    nodes: list[ManagedProcess] = []
    player = None
    ok = False
    try:
        background_dir, bg_topics = learn_backgrounds(bag_dir, params_file, out_dir)
        # The player waits for a subscriber on every image topic of the bag, background topics
        # included: listen to those here, since the fusion node loads the learned models.
        recorder = OutputRecorder(node, mcap, {**OUTPUT_TOPICS,
                                               **(GRID_TOPICS if record_grid else {})},
                                  listen_only=bg_topics if background_dir else ())
        overrides = {'occ-fusion': [('background_file', background_dir)] if background_dir
                     else []}
        for name in NODE_COMMANDS:
            nodes.append(ManagedProcess(name, node_command(name, params_file,
                                                           overrides.get(name, ())),
                                        logs / f'{name}.log', env))
        log(f'started {", ".join(f"{p.name} (pid {p.proc.pid})" for p in nodes)}')

        def listening():
            return (node.count_subscribers(topics.OCCUPANCY_POINTS_TOPIC) > 0
                    and node.count_publishers(topics.OCCUPANCY_POINTS_TOPIC) > 0
                    and node.count_publishers(topics.JOINT_STATES_TOPIC) > 0)

        if not _spin_until(executor, listening, start_timeout, nodes):
            raise RunError(f'the nodes did not come up within {start_timeout} s; last log lines:'
                           + ''.join(f'\n--- {p.name}\n{p.tail()}' for p in nodes))
        player_cmd = [_tool('occ-replay'), 'play', str(bag_dir), '--fast', '--reliable',
                      '--pace-topic', topics.JOINT_STATES_TOPIC,
                      '--pace-timeout', str(pace_timeout), '--pace-window', str(pace_window),
                      '--wait-subscribers', '30']
        player = ManagedProcess('occ-replay', player_cmd, logs / 'occ-replay.log', env)
        log('playing: ' + ' '.join(player_cmd))
        deadline = t_start + timeout
        last_report, last_done = 0.0, -1
        while player.alive():
            if time.monotonic() > deadline:
                raise RunError(f'timed out after {timeout} s with '
                               f'{len(recorder.joint_wall_ns)} of {len(stamps)} frames out')
            _spin_until(executor, lambda: False, 0.2, nodes)
            now = time.monotonic()
            done = sum(1 for s in stamps if s in recorder.joint_wall_ns)
            if (done != last_done and now - last_report >= 1.0) or now - last_report >= 10.0:
                last_report, last_done = now, done
                log(f'{done}/{len(stamps)} frames out ({now - t_start:.0f} s)')
        if player.proc.returncode != 0:
            raise RunError(f'occ-replay exited with code {player.proc.returncode}:\n'
                           f'{player.tail()}')
        pace = _player_stats(player.log_path)
        last = stamps[-1]
        _spin_until(executor, lambda: last in recorder.joint_wall_ns, pace_timeout, nodes)
        _spin_until(executor, lambda: False, 0.3, nodes)    # late diagnostics / markers
        for p in nodes:
            code = p.stop()
            if code not in (0, -signal.SIGINT, 130):
                log(f'{p.name} exited with code {code} on SIGINT; last log lines:\n{p.tail()}')
        mcap.close()
        ok = True
        summary = write_outputs(out_dir, stamps, recorder, time.monotonic() - t_start, pace)
        return summary
    finally:
        if player is not None and player.alive():
            player.stop(timeout=5)
        for p in nodes:
            if p.alive():
                p.stop()
        if not ok:
            mcap.abort()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _player_stats(log_path: Path) -> dict:
    for line in reversed(log_path.read_text(errors='replace').splitlines()):
        line = line.strip()
        if line.startswith('{'):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return {}


def build_run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='occ-mocap run',
                                description='Run occ-fusion and blob-tracker on a bag (paced '
                                            'playback, no frame dropped) and record the outputs.')
    p.add_argument('bag_dir', type=Path)
    p.add_argument('--out', type=Path, required=True, metavar='OUT_DIR')
    p.add_argument('--params', type=Path, default=None,
                   help=f'ROS params file for both nodes (default {REPO_CONFIG} when present)')
    p.add_argument('--timeout', type=float, default=3600.0, metavar='S',
                   help='give up after S seconds in all (default 3600)')
    p.add_argument('--pace-timeout', type=float, default=30.0, metavar='S',
                   help="longest wait for one frame's output before the player goes on "
                        '(default 30; the first frame includes JIT compilation)')
    p.add_argument('--pace-window', type=int, default=2, metavar='N',
                   help='frames in flight at once (default 2: the player reads and sends the '
                        'next frame set while fusion and tracker work; 1 = strictly serial)')
    p.add_argument('--start-timeout', type=float, default=60.0, metavar='S',
                   help='longest wait for the nodes to come up (default 60)')
    p.add_argument('--no-dds-profile', action='store_true',
                   help='keep Fast DDS default transports (see occ_msgs_py.dds)')
    p.add_argument('--record-grid', action='store_true',
                   help=f'also record {topics.OCCUPANCY_GRID_TOPIC} (large)')
    return p


def run_main(argv=None) -> int:
    args = build_run_parser().parse_args(argv)
    params = args.params
    if params is None and REPO_CONFIG.is_file():
        params = REPO_CONFIG
    try:
        s = run(args.bag_dir, args.out, params, timeout=args.timeout,
                pace_timeout=args.pace_timeout, pace_window=args.pace_window,
                start_timeout=args.start_timeout,
                record_grid=args.record_grid, dds_profile=not args.no_dds_profile)
    except RunError as exc:
        print(f'occ-mocap run: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('occ-mocap run: interrupted', file=sys.stderr)
        return 130
    if s['frames_processed'] < s['frames_in']:
        log(f'{s["frames_in"] - s["frames_processed"]} of {s["frames_in"]} frames produced no '
            f'output (stamps in summary.json frames_missing)')
    lat = s['latency_ms_p50']
    print(f'{s["frames_out"]}/{s["frames_in"]} frames with a pose '
          f'({s["frames_tracking"]} tracking), {s["fps"]:.2f} fps end to end, latency p50 '
          f'{lat if lat is not None else "n/a"} ms, p95 {s["latency_ms_p95"]} ms; outputs in '
          f'{args.out}')
    return 0


# -- eval -----------------------------------------------------------------------------------------
def evaluate_run(out_dir, seq_dir, plot_path=None):
    """Evaluation of ``OUT_DIR`` against ``SEQ_DIR/ground_truth.trc`` (module docstring)."""
    from blob_tracker.evaluate import evaluate, match_frames, plot_evaluation
    from occ_msgs_py.trc import read_trc

    out_dir, seq_dir = Path(out_dir), Path(seq_dir)
    out_trc = out_dir / 'keypoints.trc'
    gt_trc = seq_dir / 'ground_truth.trc'
    for path in (out_trc, gt_trc):
        if not path.is_file():
            raise ValueError(f'{path} not found')
    out = read_trc(out_trc)
    gt = read_trc(gt_trc)
    for name, data, path in (('output', out, out_trc), ('ground truth', gt, gt_trc)):
        if tuple(data.marker_names) != tuple(topics.KEYPOINT_NAMES):
            raise ValueError(f'{path}: {name} markers {data.marker_names} are not the 15 '
                             f'keypoints {list(topics.KEYPOINT_NAMES)} in that order')
    idx = match_frames(out.times, gt.times, 1.0 / gt.data_rate if gt.data_rate > 0 else None)
    pred = out.in_metres()[idx]
    not_tracking = None
    frames_csv = out_dir / 'frames.csv'
    if frames_csv.is_file():
        rows = read_frames_csv(frames_csv)
        if len(rows) != len(out.times):
            raise ValueError(f'{frames_csv} has {len(rows)} rows, {out_trc} {len(out.times)}')
        not_tracking = np.array([r['state'] != 'tracking' for r in rows], dtype=bool)
    ev = evaluate(pred, gt.in_metres(), not_tracking)
    plot = plot_evaluation(ev, plot_path or out_dir / 'eval.png', title=seq_dir.name,
                           frame_rate=gt.data_rate)
    return ev, plot


def build_eval_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='occ-mocap eval',
                                description='MPJPE, PCK and lost frames of an occ-mocap run '
                                            "against the sequence's ground_truth.trc.")
    p.add_argument('out_dir', type=Path, help='the --out of occ-mocap run')
    p.add_argument('seq_dir', type=Path, help='the sequence holding ground_truth.trc')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--plot', type=Path, default=None,
                   help='PNG to write (default OUT_DIR/eval.png)')
    return p


def eval_main(argv=None) -> int:
    from blob_tracker.evaluate import format_table

    args = build_eval_parser().parse_args(argv)
    try:
        ev, plot = evaluate_run(args.out_dir, args.seq_dir, args.plot)
    except ValueError as exc:
        print(f'occ-mocap eval: {exc}', file=sys.stderr)
        return 2
    result = {**ev.to_dict(), 'plot': str(plot)}
    write_text_atomic(Path(args.out_dir) / 'eval.json', json.dumps(result, indent=2) + '\n')
    if args.json:
        compact = {k: v for k, v in result.items() if k != 'per_frame_mm'}
        print(json.dumps(compact))
    else:
        print(format_table(ev))
        print(f'plot: {plot}')
    return 0


if __name__ == '__main__':
    sys.exit(run_main())
