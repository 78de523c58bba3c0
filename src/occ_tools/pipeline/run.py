"""``occ-mocap run``: the whole pipeline (fusion and tracker nodes) on a bag.

``occ-mocap run BAG_DIR --out OUT_DIR [--params FILE] [--timeout S] [--pace-timeout S]
[--trc-axes zup|yup] [--live [--rate R]] [--props FILE] [--background-file DIR]``
    1. starts ``occ-fusion`` and ``blob-tracker`` as processes through their console scripts
       (beside this Python), both with ``--ros-args --params-file FILE`` (default: the
       repository's ``config/occ_mocap.yaml`` when there is one), their logs in
       ``OUT_DIR/logs/``;
    2. records every output topic in this process (:class:`~occ_tools.pipeline.recorder.
       OutputRecorder`, raw subscriptions) into ``OUT_DIR/output.mcap``;
    3. once the tracker listens, runs ``occ-replay play BAG_DIR --fast --reliable --pace-topic
       /joint_states``: after each capture frame the player waits for that frame's joint states,
       so the player never outruns the pipeline and no frame is dropped for speed (the fusion
       node with ``reliable_images``, both nodes with ``skip_stale: false``: a frame waits for
       the node's thread rather than push out an older one);
    4. waits for the last frame's output, stops the nodes (SIGINT, then waits), and writes
       ``OUT_DIR/keypoints.trc`` (the 15 keypoints per capture frame, m, one row per capture
       frame of the bag, ``NaN`` where there was no pose; z up, or Y up for OpenSim with
       ``--trc-axes yup``), ``OUT_DIR/keypoints.csv`` and ``OUT_DIR/keypoints.c3d`` (the same
       keypoints, z up; :mod:`occ_tools.pipeline.outputs`), ``OUT_DIR/frames.csv`` (per
       frame: stamp, tracker state, fit quality, latency), ``OUT_DIR/skeleton.bvh`` (the tracked
       skeleton for Blender, :mod:`skeleton_ik.bvh_export`) and ``OUT_DIR/summary.json``.
    Progress goes to stderr. A node that dies is an error showing its last log lines. Every
    process runs with the Fast DDS profile :data:`occ_msgs_py.dds.FASTDDS_PROFILE` (large
    shared-memory segments, so best-effort full-size images are not lost; ``--no-dds-profile``
    to skip), and
    the fusion node gets background models learned from the bag (:func:`learn_backgrounds`).

``--live [--rate R]``
    Step 3 as a live rig delivers instead: ``occ-replay play BAG_DIR --rate R`` (default 1.0,
    real time), best effort, not paced. When the machine is slower than the frame rate the
    fusion node fuses the newest frame set and the tracker tracks the newest cloud; what they
    skip is counted, and ``summary.json`` gets ``live``: frames in, processed, with a pose, the
    fusion node's and the tracker's counts of the frames they did not process and why, and
    ``frames_unaccounted`` (:func:`live_accounting`). Latency is then the live one: from the
    frame's moment on the player's clock to its pose.

``summary.json``
    ``frames_in`` (capture frames in the bag), ``frames_processed`` (frames whose
    ``/joint_states`` arrived, with or without a pose), ``frames_out`` (frames with a pose),
    ``frames_tracking`` (state 'tracking'), ``frames_missing`` (stamps of frames with no
    output at all), ``fps`` (``frames_processed`` over the wall time from the first frame
    entering the pipeline to the last joint states), ``latency_ms_p50`` / ``_p95`` / ``_mean``
    / ``_max``, ``stages_ms`` (mean / p50 / p95 of every ``*_ms`` diagnostics value of the
    tracker and the fusion node: ``tracker.em``, ``tracker.total``, ``fusion.<...>``), the player's
    pacing counts, the run's wall time, ``cpu_ms_per_frame`` (CPU milliseconds, user + system,
    of every process of the run per processed frame, and their ``total``: on two cores what the
    machine pays), ``cpu_ms_per_frame_steady`` and ``steady_frames`` (the same once a fifth of
    the frames are out: what a further frame costs, start-up left out; :class:`SteadyCpu`),
    ``first_output_s`` (seconds from the nodes' start to the first pose), and
    ``source``: where the frames came from (``bag``
    path, ``bag_frames``, first and last stamp, and ``sequence``, the sequence ``occ-replay
    convert`` made the bag from, or null), which ``occ-mocap eval`` checks.

``OUT_DIR`` appears only when the run is complete (it is written as ``OUT_DIR.part-<pid>``); a
non-empty ``OUT_DIR`` is refused unless ``--force``.

Latency
    From the moment a frame enters the pipeline to the moment the tracker publishes its
    ``/joint_states``, on the machine's wall clock (DDS source timestamps of the two messages,
    see :mod:`occ_tools.pipeline.recorder`): the entry moment is the player's ``/clock`` tick
    for the frame's stamp, which it publishes just before the frame's first image. It covers image
    transport, synchronisation, fusion, cloud transport and tracking, and, with
    ``--pace-window 2`` (the default), the wait behind the frame before it in the pipeline
    (``--pace-window 1``: one frame in flight, no queueing).

``occ-mocap eval`` compares the outputs with a ground truth: :mod:`occ_tools.evaluate`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from occ_msgs_py import topics
from occ_msgs_py.conversions import camera_info_to_model
from occ_msgs_py.dds import PROFILE_ENV, write_profile
from occ_tools.bagio import (
    SEQUENCE_KEY,
    McapWriter,
    bag_custom_data,
    bag_info,
    read_messages,
    read_raw,
    remove_stale_parts,
)
from occ_tools.pipeline.outputs import log, write_outputs
from occ_tools.pipeline.tf import TF_STATIC_TOPIC, TF_TYPE, camera_transforms, tf_message_cdr

BIN = Path(sys.executable).parent
REPO_CONFIG = Path(__file__).resolve().parents[3] / 'config' / 'occ_mocap.yaml'
NODE_COMMANDS = ('occ-fusion', 'blob-tracker')
LOG_TAIL_LINES = 25
#: the run's own process (it records the outputs) in ``cpu_ms_per_frame``
RECORDER_NAME = 'occ-mocap run (recorder)'




class RunError(RuntimeError):
    """The offline run could not complete; the message says why."""


# -- bag frames -----------------------------------------------------------------------------------
def bag_frame_stamps(bag_dir) -> tuple[list[int], str]:
    """Capture-frame stamps (ns, sorted) of a bag and the image topic they come from.

    The frames are the stamps of the first camera's ``image_raw`` topic (background frames
    excluded); ``ValueError`` when the bag has none.
    """

    info = bag_info(bag_dir)
    image_topics = sorted(t.name for t in info.topics
                          if t.msgtype == 'sensor_msgs/msg/Image' and t.name.endswith('/image_raw')
                          and not topics.is_background_topic(t.name))
    if not image_topics:
        raise ValueError(f'{bag_dir}: no capture image topic (/camN/image_raw) in the bag')
    first = image_topics[0]
    stamps = sorted({t for _topic, _type, t, _data in read_raw(bag_dir, topics=[first])})
    if not stamps:
        raise ValueError(f'{bag_dir}: {first} holds no message')
    return stamps, first


def bag_cameras(bag_dir) -> dict:
    """``{camera index: CameraModel}`` from the first ``/camN/camera_info`` of each camera."""
    info = bag_info(bag_dir)
    wanted = {t.name for t in info.topics if t.msgtype == 'sensor_msgs/msg/CameraInfo'}
    cameras = {}
    for topic, _t, msg in read_messages(bag_dir, topics=wanted):
        index = topics.camera_index(topic)
        if index is not None and index not in cameras:
            try:
                cameras[index] = camera_info_to_model(msg, name=topics.camera_name(index))
            except ValueError as exc:
                log(f'{topic}: {exc}; no /tf_static for it')
                cameras[index] = None
        if len(cameras) == len(wanted):
            break
    return {i: c for i, c in cameras.items() if c is not None}


# -- processes ------------------------------------------------------------------------------------
class SteadyCpu:
    """CPU per frame once the run is going: from the moment a fifth of the frames are out
    (start-up, the automatic start and the limb calibration behind) to the end, every process's
    CPU time over the frames processed in between. Start-up (imports, tables, background
    models) is most of a short run's ``cpu_ms_per_frame``; this is what each further frame
    costs."""

    #: the share of the frames out before the steady span begins
    FROM = 0.2

    def __init__(self, frames: int):
        self.start_after = max(1, int(round(frames * self.FROM)))
        self.first = None       # (frames done, {process: CPU s}) at the span's start

    def mark(self, done: int, cpu_s: dict, recorder_cpu_s: float) -> None:
        """Called with the frames out so far and every process's CPU seconds."""
        if self.first is None and done >= self.start_after:
            self.first = (done, {**cpu_s, RECORDER_NAME: recorder_cpu_s})

    def summary(self, processed: int, cpu_s: dict) -> dict:
        """``cpu_ms_per_frame_steady`` (per process and ``total``) and ``steady_frames``, or
        nothing when the span has fewer than 5 frames (a short or stalled run)."""
        if self.first is None or processed - self.first[0] < 5:
            return {}
        done0, cpu0 = self.first
        n = processed - done0
        per = {name: round(1e3 * (c - cpu0.get(name, 0.0)) / n, 2) for name, c in cpu_s.items()}
        per['total'] = round(sum(per.values()), 2)
        return {'cpu_ms_per_frame_steady': per, 'steady_frames': n}


class ManagedProcess:
    """A child process whose stdout and stderr go to a log file; ``tail()`` reads it back."""

    def __init__(self, name: str, cmd: list[str], log_path: Path, env: dict):
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, 'w')
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     text=True)
        self.started_ns = time.time_ns()
        self.cpu_s = 0.0

    def alive(self) -> bool:
        return self.proc.poll() is None

    def sample_cpu(self) -> float:
        """CPU seconds (user + system) the process has used, read from ``/proc`` while it
        runs; the last value read once it has exited (0 where /proc is not there)."""
        try:
            fields = Path(f'/proc/{self.proc.pid}/stat').read_text().rsplit(')', 1)[1].split()
            self.cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
        except (OSError, IndexError, ValueError):
            pass
        return self.cpu_s

    def tail(self, lines: int = LOG_TAIL_LINES) -> str:
        if not self._log.closed:      # stop() closes it; the file is still there to read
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
def learn_backgrounds(bag_dir, params_file, out_dir, background_file=None
                      ) -> tuple[Path | None, list[str]]:
    """Learn the fusion node's background models from the bag, before the run.

    The fusion node learns them from the background topics, which it reads best effort; the
    player sends those frames in one burst at start-up, while DDS discovery may still be
    matching its subscriptions, and a lost background frame stalls the node. So the offline run
    learns them here, exactly as the node would (:meth:`BackgroundModel.from_frames` on the
    first ``background_frames`` frames of each camera's background topic, the same
    ``background_sigma_floor``), saves ``OUT_DIR/background/<camera>.npz`` and gives the node
    that directory as ``background_file``.

    Returns the directory (None when the node does not learn a background: silhouette input, a
    ``background_file`` already set, in the params or as ``background_file`` here, or no
    background topics in the bag) and the background topics of the bag.
    """
    import yaml

    from occ_fusion.background import BackgroundModel
    from occ_fusion.params import NODE_NAME as FUSION_NODE
    from occ_fusion.params import FusionNodeConfig, resolve_cameras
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
    if background_file is not None:
        config = dataclasses.replace(config, background_file=str(background_file))
    in_bag = {t.name for t in bag_info(bag_dir).topics}
    # the node's names are relative (they resolve in its namespace); the run's nodes are in the
    # root namespace, where the bag's absolute names are theirs
    names = {c.index: '/' + c.background.lstrip('/') for c in cameras}
    bg_topics = [names[c.index] for c in cameras if names[c.index] in in_bag]
    if config.input_mode != 'images' or config.background_file or not bg_topics:
        return None, bg_topics
    missing = [names[c.index] for c in cameras if names[c.index] not in in_bag]
    if missing:
        images = sorted(t for t in in_bag if t.endswith('/image_raw')
                        and not t.endswith('/background/image_raw'))
        absent = [c for c in cameras if '/' + c.image.lstrip('/') not in in_bag]
        if absent:     # the params file is for another rig
            raise RunError(
                f'{bag_dir}: no background frames on {", ".join(missing)}: the params file '
                f'({params_file or "the defaults"}) names {len(cameras)} cameras in '
                f'image_topics, the bag has {len(images)} ({", ".join(images)}); pass '
                f"--params with image_topics for the bag's cameras (config/uu_seated.yaml "
                f'is an example)')
        raise RunError(f'{bag_dir}: no background frames on {", ".join(missing)}')
    frames = {names[c.index]: [] for c in cameras}
    for topic, _t, msg in read_messages(bag_dir, topics=bg_topics):
        if len(frames[topic]) < config.background_frames:
            frames[topic].append(np.array(image_to_rgb(msg)))
    out = Path(out_dir) / 'background'
    out.mkdir(parents=True, exist_ok=True)
    for c in cameras:
        BackgroundModel.from_frames(frames[names[c.index]],
                                    sigma_floor=config.background_sigma_floor
                                    ).save(out / f'{c.name}.npz')
    log(f'learned {len(cameras)} background models from {len(frames[bg_topics[0]])} '
        f'frames each -> {out}')
    return out, bg_topics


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
        pace_window: int = 2, start_timeout: float = 60.0, record_grid: bool = False,
        dds_profile: bool = True, force: bool = False, trc_axes: str = 'zup',
        live_rate: float | None = None, props_file=None, background_file=None,
        smooth: int = 0) -> dict:
    """The offline run (module docstring). Returns the summary; raises RunError.

    ``smooth`` (an odd number of frames > 1) also writes the zero-lag smoothed copies of the
    motion files (:func:`occ_tools.smooth.smooth_run`) before the folder is moved into place.

    Everything is written into ``OUT_DIR.part-<pid>`` beside ``out_dir``, renamed to ``out_dir``
    once the run is complete: an interrupted or failed run never leaves outputs that look
    current (its logs stay in the ``.part`` folder, which the next run of that name removes).
    A non-empty ``out_dir`` is replaced only with ``force``, and only at the end.

    ``dds_profile``: run every process with :data:`occ_msgs_py.dds.FASTDDS_PROFILE` (unless the
    environment already names a profile file).

    ``live_rate``: play as a live rig would deliver (``--live``): at ``live_rate`` times real
    time, best effort, not paced; the nodes work on the newest frame set and count what they
    skip, and the summary's ``live`` says where every frame went (:func:`live_accounting`).

    ``props_file`` / ``background_file``: the fusion node's parameters of those names (over the
    params file's): static props (:mod:`occ_fusion.props`), and background models to use instead
    of learning them from the bag (``occ-mocap prop-background`` writes such a directory).
    """
    if live_rate is not None and not live_rate > 0:
        raise RunError(f'--rate must be > 0, got {live_rate}')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from occ_tools.pipeline.recorder import GRID_TOPICS, OUTPUT_TOPICS, OutputRecorder

    t_start = time.monotonic()
    cpu0 = time.process_time()
    bag_dir, out_dir = Path(bag_dir), Path(out_dir)
    try:
        stamps, image_topic = bag_frame_stamps(bag_dir)
    except (FileNotFoundError, ValueError) as exc:
        raise RunError(str(exc)) from None
    if props_file is not None:
        from occ_fusion.props import Props
        props_file = Path(props_file).resolve()
        try:
            Props.load(props_file)
        except ValueError as exc:
            raise RunError(f'--props: {exc}') from None
    if background_file is not None:
        background_file = Path(background_file).resolve()
        if not background_file.is_dir():
            raise RunError(f'--background-file {background_file}: no such directory (of '
                           '<camera>.npz models)')
    if params_file is not None:
        params_file = Path(params_file)
        if not params_file.is_file():
            raise RunError(f'params file {params_file} not found')
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())) and not force:
        raise RunError(f'{out_dir} exists and is not empty; pass --force to replace it (at the '
                       'end of a complete run)')
    final_dir = out_dir
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_parts(final_dir)
    out_dir = final_dir.with_name(f'{final_dir.name}.part-{os.getpid()}')
    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir()
    logs = out_dir / 'logs'
    logs.mkdir(exist_ok=True)
    log(f'{bag_dir}: {len(stamps)} capture frames on {image_topic}; outputs in {final_dir} '
        f'(written in {out_dir.name} until the run is complete)')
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
    mcap = McapWriter(out_dir / 'output.mcap')
    nodes: list[ManagedProcess] = []
    player = None
    ok = False
    try:
        background_dir, bg_topics = learn_backgrounds(bag_dir, params_file, out_dir,
                                                      background_file)
        # The player waits for a subscriber on every image topic of the bag, background topics
        # included: listen to those here, since the fusion node loads the learned models.
        recorder = OutputRecorder(node, mcap, {**OUTPUT_TOPICS,
                                               **(GRID_TOPICS if record_grid else {})},
                                  listen_only=bg_topics if background_dir else ())
        # bag time everywhere: the nodes' clocks follow the player's /clock
        sim_time = [('use_sim_time', 'true')]
        # lossless unless live: reliable images, and a frame set or a cloud waits for the
        # node's thread instead of pushing out an older one
        keep = [('skip_stale', 'false')] if live_rate is None else []
        lossless = keep + [('reliable_images', 'true')] if live_rate is None else []
        given = [(k, v) for k, v in (('props_file', props_file),
                                     ('background_file', background_file)) if v is not None]
        overrides = {'occ-fusion': sim_time + lossless + given
                     + ([('background_file', background_dir)] if background_dir else []),
                     'blob-tracker': sim_time + keep}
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
        if live_rate is None:
            player_cmd = [_tool('occ-replay'), 'play', str(bag_dir), '--fast', '--reliable',
                          '--pace-topic', topics.JOINT_STATES_TOPIC,
                          '--pace-timeout', str(pace_timeout), '--pace-window',
                          str(pace_window), '--wait-subscribers', '30']
        else:
            player_cmd = [_tool('occ-replay'), 'play', str(bag_dir), '--rate', str(live_rate),
                          '--wait-subscribers', '30']
        player = ManagedProcess('occ-replay', player_cmd, logs / 'occ-replay.log', env)
        log('playing: ' + ' '.join(player_cmd))
        deadline = t_start + timeout
        last_report, last_done = 0.0, -1
        steady = SteadyCpu(len(stamps))
        while player.alive():
            if time.monotonic() > deadline:
                raise RunError(f'timed out after {timeout} s with '
                               f'{len(recorder.joint_wall_ns)} of {len(stamps)} frames out')
            _spin_until(executor, lambda: False, 0.2, nodes)
            for p in (*nodes, player):
                p.sample_cpu()
            now = time.monotonic()
            done = sum(1 for s in stamps if s in recorder.joint_wall_ns)
            steady.mark(done, {p.name: p.cpu_s for p in (*nodes, player)},
                        time.process_time() - cpu0)
            if (done != last_done and now - last_report >= 1.0) or now - last_report >= 10.0:
                last_report, last_done = now, done
                log(f'{done}/{len(stamps)} frames out ({now - t_start:.0f} s)')
        if player.proc.returncode != 0:
            raise RunError(f'occ-replay exited with code {player.proc.returncode}:\n'
                           f'{player.tail()}')
        pace = _player_stats(player.log_path)
        last = stamps[-1]
        if live_rate is None:
            _spin_until(executor, lambda: last in recorder.joint_wall_ns, pace_timeout, nodes)
        else:
            # live: frames may be skipped, so wait until every frame is accounted for (or the
            # outputs have been quiet for 3 s)
            def settled():
                quiet = (recorder.last_wall_ns is not None
                         and time.time_ns() - recorder.last_wall_ns > 3e9)
                return quiet or live_accounting(stamps, recorder)['frames_unaccounted'] == 0
            _spin_until(executor, settled, pace_timeout, nodes)
        _spin_until(executor, lambda: False, 0.3, nodes)    # late diagnostics / markers
        cpu_s = {p.name: p.sample_cpu() for p in (*nodes, player)}
        cpu_s[RECORDER_NAME] = time.process_time() - cpu0
        for p in nodes:
            code = p.stop()
            if code not in (0, -signal.SIGINT, 130):
                log(f'{p.name} exited with code {code} on SIGINT; last log lines:\n{p.tail()}')
        # the cameras for Foxglove's 3D panel, at the first capture frame (inside the bag's span)
        mcap.add_topic(TF_STATIC_TOPIC, TF_TYPE)
        mcap.write_raw(TF_STATIC_TOPIC, tf_message_cdr(camera_transforms(bag_cameras(bag_dir)),
                                                       stamps[0]), stamps[0])
        mcap.close()
        ok = True
        source = {'bag': str(bag_dir.resolve()), 'bag_frames': len(stamps),
                  'bag_first_stamp_ns': int(stamps[0]), 'bag_last_stamp_ns': int(stamps[-1]),
                  'sequence': bag_custom_data(bag_dir).get(SEQUENCE_KEY)}
        processed = max(1, sum(1 for s in stamps if s in recorder.joint_wall_ns))
        posed = [recorder.joint_wall_ns[s] for s in stamps if recorder.joint_has_pose.get(s)]
        cost = {'cpu_ms_per_frame': {name: round(1e3 * c / processed, 2)
                                     for name, c in cpu_s.items()},
                'first_output_s': round((min(posed) - nodes[0].started_ns) / 1e9, 3)
                if posed else None}
        cost['cpu_ms_per_frame']['total'] = round(sum(cost['cpu_ms_per_frame'].values()), 2)
        cost.update(steady.summary(processed, cpu_s))
        if live_rate is not None:
            cost['live'] = {'rate': live_rate, **live_accounting(stamps, recorder)}
        summary = write_outputs(out_dir, stamps, recorder, time.monotonic() - t_start, pace,
                                source, trc_axes=trc_axes, extra=cost)
        if smooth > 1:
            from occ_tools.smooth import smooth_run

            try:
                smooth_run(out_dir, smooth, log=log)
            except (ValueError, OSError) as exc:   # the run's outputs stand; say why these do not
                log(f'--smooth: {exc}; the smoothed files are not written')
        _move_into_place(out_dir, final_dir)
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


#: Fusion diagnostics that count frames: fused, or not and why.
FUSION_FRAME_COUNTS = ('sets_fused', 'sets_skipped', 'frames_incomplete', 'sets_too_few_cameras',
                       'sets_waiting')


def live_accounting(stamps, recorder) -> dict:
    """Where every capture frame of a live run went, from the nodes' last diagnostics.

    ``frames_in`` (the bag's), ``frames_processed`` (joint states received: a pose or "no
    person"), ``poses_out`` (with a pose), the fusion node's counts (``fusion``: sets fused,
    skipped for a newer one, incomplete -- an image never came --, too few cameras, still
    waiting; ``lost_by_middleware``: images the middleware reported lost), the tracker's
    (``tracker``: ``frames`` tracked, ``frames_skipped`` for a newer cloud) and
    ``frames_unaccounted``: frames in minus those processed and those counted as not
    processed (0 when every frame is accounted for; more when whole frames never reached the
    fusion node, or outputs were lost on the way back).
    """
    def count(values, key):
        try:
            return int(float(values.get(key, 0)))
        except ValueError:
            return 0

    def totals(diags, keys):
        # the counters only grow: the largest value of each is the newest (a 'waiting' status
        # may carry the node's clock as its stamp, so the newest stamp is not the newest status)
        return {k: max((count(v, k) for v in diags.values()), default=0) for k in keys}

    fused = totals(recorder.fusion_diag, tuple(k for k in FUSION_FRAME_COUNTS
                                               if k != 'sets_waiting') + ('lost_by_middleware',))
    newest = max(recorder.fusion_diag.values(), key=lambda v: count(v, 'sets_fused'),
                 default={})
    fused['sets_waiting'] = count(newest, 'sets_waiting')
    tracked = totals(recorder.tracker_diag, ('frames', 'frames_skipped'))
    processed = sum(1 for s in stamps if s in recorder.joint_wall_ns)
    not_processed = (fused['sets_skipped'] + fused['frames_incomplete']
                     + fused['sets_too_few_cameras'] + fused['sets_waiting']
                     + tracked['frames_skipped'])
    return {'frames_in': len(stamps), 'frames_processed': processed,
            'poses_out': sum(1 for s in stamps if recorder.joint_has_pose.get(s)),
            'fusion': fused, 'tracker': tracked,
            'frames_unaccounted': len(stamps) - processed - not_processed}


def _move_into_place(work_dir: Path, final_dir: Path) -> None:
    """Rename the finished ``work_dir`` to ``final_dir``, replacing what was there."""
    if final_dir.exists():
        old = final_dir.with_name(f'{final_dir.name}.old-{os.getpid()}')
        os.replace(final_dir, old)
        os.replace(work_dir, final_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(work_dir, final_dir)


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
    p.add_argument('--force', action='store_true',
                   help='replace a non-empty OUT_DIR (once the new run is complete)')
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
    p.add_argument('--trc-axes', choices=('zup', 'yup'), default='zup',
                   help='axes of keypoints.trc: zup (the world, default) or yup (OpenSim: X <- '
                        'y, Y <- z, Z <- x, as Pose2Sim converts); keypoints.csv and .c3d stay '
                        'z up')
    p.add_argument('--smooth', type=int, default=0, metavar='FRAMES',
                   help='also write keypoints_smoothed.trc/.csv/.c3d and skeleton_smoothed.bvh, '
                        'a zero-lag centred mean over this odd number of frames (5 suits 25-30 '
                        'fps; offline only: it looks ahead; occ-mocap smooth does it later)')
    p.add_argument('--live', action='store_true',
                   help='play as a live rig delivers: at --rate times real time, best effort, '
                        'not paced; the nodes fuse and track the newest frame and count what '
                        'they skip (summary.json "live")')
    p.add_argument('--rate', type=float, default=1.0,
                   help='with --live: playback speed factor (default 1.0: real time)')
    p.add_argument('--record-grid', action='store_true',
                   help=f'also record {topics.OCCUPANCY_GRID_TOPIC} (large)')
    p.add_argument('--props', type=Path, default=None, metavar='FILE',
                   help="static props (a chair: boxes, occ_fusion.props): the fusion's "
                        'props_file')
    p.add_argument('--background-file', type=Path, default=None, metavar='DIR',
                   help='background models to use instead of learning them from the bag (the '
                        "fusion's background_file; occ-mocap prop-background writes one)")
    return p


def run_main(argv=None) -> int:
    parser = build_run_parser()
    args = parser.parse_args(argv)
    if args.smooth:
        from occ_tools.keypoint_smoothing import check_window

        try:
            check_window(args.smooth, '--smooth')
        except ValueError as exc:
            parser.error(str(exc))
    params = args.params
    if params is None and REPO_CONFIG.is_file():
        params = REPO_CONFIG
    try:
        s = run(args.bag_dir, args.out, params, timeout=args.timeout,
                pace_timeout=args.pace_timeout, pace_window=args.pace_window,
                start_timeout=args.start_timeout,
                record_grid=args.record_grid, dds_profile=not args.no_dds_profile,
                force=args.force, trc_axes=args.trc_axes,
                live_rate=args.rate if args.live else None, props_file=args.props,
                background_file=args.background_file, smooth=args.smooth)
    except RunError as exc:
        print(f'occ-mocap run: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('occ-mocap run: interrupted', file=sys.stderr)
        return 130
    if s['frames_processed'] < s['frames_in']:
        log(f'{s["frames_in"] - s["frames_processed"]} of {s["frames_in"]} frames produced no '
            f'output (stamps in summary.json frames_missing)')
    live = s.get('live')
    if live:
        f, t = live['fusion'], live['tracker']
        print(f'live at {live["rate"]}x: {live["frames_processed"]}/{live["frames_in"]} frames '
              f'processed ({live["poses_out"]} with a pose); not processed: fusion skipped '
              f'{f["sets_skipped"]}, incomplete {f["frames_incomplete"]}, too few cameras '
              f'{f["sets_too_few_cameras"]}, waiting {f["sets_waiting"]}; tracker skipped '
              f'{t["frames_skipped"]}; unaccounted {live["frames_unaccounted"]}')
    lat = s['latency_ms_p50']
    print(f'{s["frames_out"]}/{s["frames_in"]} frames with a pose '
          f'({s["frames_tracking"]} tracking), {s["fps"]:.2f} fps end to end, latency p50 '
          f'{lat if lat is not None else "n/a"} ms, p95 {s["latency_ms_p95"]} ms; outputs in '
          f'{args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(run_main())
