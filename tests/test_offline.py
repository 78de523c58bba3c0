"""``occ-mocap run``: the fusion and tracker nodes as processes on a tiny synthetic bag, paced
playback, the recorded MCAP, TRC, frames.csv and summary; its errors; and the summary maths."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from occ_msgs_py import topics
from occ_tools.pipeline.outputs import percentile, stage_statistics
from occ_tools.pipeline.run import RECORDER_NAME, SteadyCpu, run_main

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
CAMERAS = 4
FRAMES = 5


def test_stage_statistics_and_percentiles():
    diags = {1: {'em_ms': '1.0', 'total_ms': '4.0', 'state': 'tracking'},
             2: {'em_ms': '3.0', 'total_ms': '6.0', 'fit_quality': '0.9'}}
    stats = stage_statistics(diags, 'tracker')
    assert set(stats) == {'tracker.em', 'tracker.total'}
    assert stats['tracker.em'] == {'mean': 2.0, 'p50': 2.0, 'p95': 2.9, 'n': 2}
    assert percentile([None, 1.0, 3.0, float('nan')], 50) == 2.0
    assert percentile([], 95) is None


def small_params(path: Path, cameras: int = CAMERAS, background_frames: int = 3,
                 voxel: float = 0.04, **tracker) -> Path:
    """The project's params file cut down to ``cameras`` cameras and a coarse grid."""
    data = yaml.safe_load((ROOT / 'config' / 'occ_mocap.yaml').read_text())
    fusion = data['occ_fusion']['ros__parameters']
    for key, leaf in (('image_topics', 'image_raw'), ('camera_info_topics', 'camera_info'),
                      ('background_topics', 'background/image_raw'),
                      ('silhouette_topics', 'silhouette')):
        fusion[key] = [f'/cam{i}/{leaf}' for i in range(cameras)]
    fusion.update(background_frames=background_frames, voxel_size=voxel, publish_grid=False)
    data['blob_tracker']['ros__parameters']['tracker'].update(voxel_size_m=voxel, **tracker)
    path.write_text(yaml.safe_dump(data))
    return path


def synth_bag(root: Path, cameras: int, frames: int, width: int = 160, height: int = 120):
    """A synthetic sequence of the embedded walk (``frames`` at 25 fps, 3 background frames)
    under ``root``, and its bag: ``(seq, bag)``."""
    from occ_tools.synth.procedural_motion import write_walk_bvh

    motion = write_walk_bvh(root / 'walk.bvh', seconds=frames / 25.0 + 0.2, fps=25.0)
    seq, bag = root / 'seq', root / 'bag'
    subprocess.run([str(VENV_BIN / 'occ-synth'), str(seq), '--motion', str(motion),
                    '--cameras', str(cameras), '--frames', str(frames), '--width', str(width),
                    '--height', str(height), '--background-frames', '3'],
                   check=True, capture_output=True)
    subprocess.run([str(VENV_BIN / 'occ-replay'), 'convert', str(seq), str(bag), '--quiet'],
                   check=True, capture_output=True)
    return seq, bag


@pytest.fixture(scope='module')
def tiny_bag(tmp_path_factory):
    """A 4-camera, 160x120, 5-frame synthetic sequence of the embedded walk, and its bag."""
    return synth_bag(tmp_path_factory.mktemp('tiny'), CAMERAS, FRAMES)


def test_steady_cpu_counts_only_the_frames_after_the_first_fifth():
    steady = SteadyCpu(50)
    assert steady.start_after == 10
    steady.mark(3, {'occ-fusion': 1.0}, 2.0)          # start-up: not counted
    steady.mark(12, {'occ-fusion': 1.5}, 2.5)         # the span starts here
    steady.mark(30, {'occ-fusion': 9.0}, 9.0)         # later marks change nothing
    got = steady.summary(50, {'occ-fusion': 2.26, RECORDER_NAME: 2.88})   # 38 frames later
    assert got == {'cpu_ms_per_frame_steady': {'occ-fusion': 20.0, RECORDER_NAME: 10.0,
                                               'total': 30.0}, 'steady_frames': 38}
    short = SteadyCpu(5)
    short.mark(1, {'occ-fusion': 1.0}, 1.0)
    assert short.summary(5, {'occ-fusion': 2.0, RECORDER_NAME: 2.0}) == {}   # 4 frames: none
    assert SteadyCpu(100).summary(100, {}) == {}      # never reached a fifth


@pytest.mark.ros
def test_a_stopped_process_still_shows_its_last_log_lines(tmp_path):
    """stop() closes the log; the run then reads its tail for a node that exited badly (it
    raised ValueError on the closed file, and the whole run with it)."""
    import os
    import time

    from occ_tools.pipeline.run import ManagedProcess

    # Python's SIGINT handler even where the test runs with SIGINT ignored (a background job)
    script = ('import signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); '
              'print("up", flush=True); time.sleep(60)')
    p = ManagedProcess('sleeper', [sys.executable, '-c', script], tmp_path / 'sleeper.log',
                       dict(os.environ))
    for _ in range(100):
        if 'up' in (tmp_path / 'sleeper.log').read_text():
            break
        time.sleep(0.05)
    assert p.stop(timeout=5) not in (None, 0)
    assert p.tail().splitlines()[0] == 'up' and 'KeyboardInterrupt' in p.tail()


def test_run_writes_every_output_for_every_frame(tiny_bag, tmp_path, ros_domain_id, capsys):
    from mcap.reader import make_reader

    from occ_tools.trc import read_trc

    seq, bag = tiny_bag
    out = tmp_path / 'out'
    params = small_params(tmp_path / 'params.yaml')
    assert run_main([str(bag), '--out', str(out), '--params', str(params),
                     '--timeout', '120', '--smooth', '3']) == 0
    printed = capsys.readouterr()
    summary = json.loads((out / 'summary.json').read_text())
    for key in ('frames_in', 'frames_out', 'fps', 'latency_ms_p50', 'latency_ms_p95',
                'stages_ms'):
        assert key in summary
    # paced playback: every frame went through both nodes, none timed out
    assert summary['frames_in'] == FRAMES
    assert summary['frames_processed'] == FRAMES, printed.err
    assert summary['pacing']['paced'] == FRAMES and summary['pacing']['timed_out'] == 0
    assert summary['fps'] > 0 and summary['latency_ms_p50'] > 0
    assert summary['latency_ms_p95'] >= summary['latency_ms_p50']
    assert 'tracker.total' in summary['stages_ms']
    # what each process cost per frame, and when the first pose came (null: no pose)
    cpu = summary['cpu_ms_per_frame']
    assert set(cpu) == {'occ-fusion', 'blob-tracker', 'occ-replay', 'occ-mocap run (recorder)',
                        'total'}
    assert all(v > 0 for v in cpu.values())
    assert abs(cpu['total'] - sum(v for k, v in cpu.items() if k != 'total')) < 0.05
    assert 'first_output_s' in summary
    # every drop the nodes counted, by reason (a paced run of 5 frames drops nothing)
    drops = summary['drops']
    assert {'rejected_images', 'lost_by_middleware', 'sets_too_few_cameras',
            'sync_drops_late'} <= set(drops['fusion'])
    assert drops['tracker'] == {'bad_inputs': 0, 'grids_too_few_cameras': 0}
    assert not any(drops['fusion'].values()), drops
    # the backgrounds were learned from the bag before the run and loaded by the node
    assert sorted(p.name for p in (out / 'background').glob('*.npz')) == [
        f'cam{i}.npz' for i in range(CAMERAS)]
    fusion_log = (out / 'logs' / 'occ-fusion.log').read_text()
    assert 'background learned from' not in fusion_log, fusion_log
    # the MCAP opens with the mcap library, ros2msg schemas, every output topic, one per frame
    from occ_tools.bagio import bag_info

    span = bag_info(bag)
    with open(out / 'output.mcap', 'rb') as f:
        reader = make_reader(f)
        summary_mcap = reader.get_summary()
        assert {s.encoding for s in summary_mcap.schemas.values()} == {'ros2msg'}
        counts, outside = {}, []
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if not span.start_ns <= message.log_time <= span.end_ns:
                outside.append((channel.topic, message.log_time))
    # bag time everywhere: every output lies in the bag's span (no wall-clock stamps)
    assert not outside, outside[:5]
    # Foxglove's 3D panel: the cameras once, the subject's links per posed frame, its URDF
    assert counts.get('/tf_static') == 1
    posed = sum(r.split(',')[5] == '1' for r in (out / 'frames.csv').read_text().splitlines()[1:])
    assert counts.get('/tf', 0) == posed
    if posed:        # this tiny rig may never find the person (see skeleton.bvh below)
        assert counts.get(topics.ROBOT_DESCRIPTION_TOPIC)
    for topic in (topics.OCCUPANCY_POINTS_TOPIC, topics.JOINT_STATES_TOPIC,
                  topics.KEYPOINTS_TOPIC, topics.TRACKER_DIAGNOSTICS_TOPIC):
        assert counts.get(topic) == FRAMES, counts
    trc = read_trc(out / 'keypoints.trc')
    assert trc.positions.shape == (FRAMES, len(topics.KEYPOINT_NAMES), 3)
    assert tuple(trc.marker_names) == topics.KEYPOINT_NAMES
    gt = read_trc(seq / 'ground_truth.trc')
    np.testing.assert_allclose(trc.times, gt.times, atol=1e-6)
    rows = (out / 'frames.csv').read_text().splitlines()
    assert len(rows) == FRAMES + 1
    # skeleton.bvh exactly when some frame had a pose (a tiny rig may never find the person;
    # the run then says so)
    if any(r.split(',')[5] == '1' for r in rows[1:]):
        assert (out / 'skeleton.bvh').is_file()
        assert (out / 'skeleton_smoothed.bvh').is_file()     # --smooth
    else:
        assert 'skeleton.bvh not written' in printed.err
        assert 'skeleton_smoothed.bvh not written' in printed.err
    smoothed = read_trc(out / 'keypoints_smoothed.trc')       # --smooth: beside the originals
    assert smoothed.positions.shape == trc.positions.shape
    assert (out / 'keypoints_smoothed.csv').is_file() and (out / 'keypoints_smoothed.c3d').is_file()
    assert not list(out.glob('*.part'))
    # where the frames came from, for occ-mocap eval; no work folder left behind
    assert summary['source']['bag'] == str(bag.resolve())
    assert summary['source']['sequence'] == str(seq.resolve())
    assert summary['source']['bag_frames'] == FRAMES
    assert not list(tmp_path.glob('out.part-*'))
    # an earlier run's outputs are never overwritten by accident
    assert run_main([str(bag), '--out', str(out), '--params', str(params)]) == 1
    assert '--force' in capsys.readouterr().err


def test_run_errors_are_clear(tmp_path, capsys):
    assert run_main([str(tmp_path / 'missing'), '--out', str(tmp_path / 'o')]) == 1
    assert 'no such bag directory' in capsys.readouterr().err
    (tmp_path / 'empty').mkdir()
    assert run_main([str(tmp_path / 'empty'), '--out', str(tmp_path / 'o')]) == 1
    assert 'not a rosbag2 directory' in capsys.readouterr().err
    with pytest.raises(SystemExit):     # checked before anything starts
        run_main([str(tmp_path / 'empty'), '--out', str(tmp_path / 'o'), '--smooth', '4'])
    assert '--smooth must be an odd number of frames' in capsys.readouterr().err


def test_a_params_file_for_another_rig_is_named_with_both_camera_counts(tiny_bag, tmp_path):
    """The project's params file names 8 cameras; a 4-camera bag run with it stops before any
    node starts, saying both counts and what to pass (it said only "no background frames on
    /cam4/background/image_raw, ..."). A bag that has the cameras but lacks some of their
    backgrounds keeps the plain message."""
    from occ_tools.pipeline.run import RunError, learn_backgrounds

    _seq, bag = tiny_bag
    with pytest.raises(RunError, match=r'names 8 cameras in image_topics, the bag has 4 '
                                       r'\(/cam0/image_raw, .*/cam3/image_raw\); pass --params'):
        learn_backgrounds(bag, ROOT / 'config' / 'occ_mocap.yaml', tmp_path / 'out')
    data = yaml.safe_load(small_params(tmp_path / 'p.yaml').read_text())
    fusion = data['occ_fusion']['ros__parameters']
    fusion['background_topics'][3] = '/cam3/bg_elsewhere'
    (tmp_path / 'p.yaml').write_text(yaml.safe_dump(data))
    with pytest.raises(RunError, match=r'no background frames on /cam3/bg_elsewhere$'):
        learn_backgrounds(bag, tmp_path / 'p.yaml', tmp_path / 'out')
    # a background directory given to the run: nothing is learned from the bag
    assert learn_backgrounds(bag, small_params(tmp_path / 'p2.yaml'), tmp_path / 'out2',
                             background_file=tmp_path)[0] is None
    assert not (tmp_path / 'out2').exists()


def test_run_checks_props_and_background_file_before_starting(tiny_bag, tmp_path, capsys):
    _seq, bag = tiny_bag
    bad = tmp_path / 'props.yaml'
    bad.write_text('props: [1]\n')
    assert run_main([str(bag), '--out', str(tmp_path / 'o'), '--props', str(bad)]) == 1
    assert f'--props: props file {bad}: props[0]' in capsys.readouterr().err
    assert run_main([str(bag), '--out', str(tmp_path / 'o'), '--background-file',
                     str(tmp_path / 'nope')]) == 1
    assert 'no such directory' in capsys.readouterr().err
    assert not (tmp_path / 'o').exists() and not list(tmp_path.glob('o.part-*'))


@pytest.mark.ros
def test_run_reports_a_node_that_dies(tiny_bag, tmp_path, ros_domain_id, capsys):
    _, bag = tiny_bag
    params = small_params(tmp_path / 'params.yaml', e_step='nonsense')
    assert run_main([str(bag), '--out', str(tmp_path / 'out'), '--params', str(params),
                     '--start-timeout', '30']) == 1
    err = capsys.readouterr().err
    assert 'blob-tracker exited' in err and 'e_step' in err
    # a failed run leaves no outputs under the final name, its logs in the work folder
    assert not (tmp_path / 'out').exists()
    (work,) = tmp_path.glob('out.part-*')
    assert (work / 'logs' / 'blob-tracker.log').is_file() and str(work) in err


def test_skeleton_motion_is_rebuilt_from_joint_states(tmp_path):
    """skeleton.bvh comes from the recorded /joint_states and /skeleton/model: its joints are
    where forward kinematics of the published poses puts them; frames without a pose hold."""
    from types import SimpleNamespace

    from blob_tracker.joint_state import pose_to_joint_state
    from blob_tracker.messages import model_yaml
    from occ_tools.bvh import read_bvh
    from occ_tools.pipeline.outputs import write_skeleton_motion
    from skeleton_ik.fk import forward_kinematics
    from skeleton_ik.model import load_model
    from skeleton_ik.pose import Pose

    model = load_model().scaled(1.6)
    rng = np.random.default_rng(5)
    lo, hi = np.asarray(model.limits).T
    poses = [Pose.for_model(model, root_translation=[0.1 * i, 0.0, 0.9],
                            root_rotation=[0.0, 0.0, 0.3 * i], angles=rng.uniform(lo, hi) * 0.5)
             for i in range(3)]
    stamps = [1_000, 2_000, 3_000, 4_000]
    states = {s: pose_to_joint_state(p, model) for s, p in zip(stamps, poses, strict=False)}
    states[4_000] = ([], [])  # the last frame had no pose
    recorder = SimpleNamespace(model_yaml=model_yaml(model), joint_states=states,
                               joint_has_pose={s: bool(v[1]) for s, v in states.items()})
    path = write_skeleton_motion(tmp_path / 'skeleton.bvh', stamps, recorder, 25.0)
    bvh = read_bvh(path)
    assert bvh.num_frames == 4
    joints = bvh.global_positions()
    wrist = bvh.joint_names.index('l_elbow_flexion_End')
    for f, pose in enumerate(poses):
        np.testing.assert_allclose(joints[f, wrist],
                                   forward_kinematics(model, pose).position('l_elbow_flexion'),
                                   atol=1e-4)
    np.testing.assert_allclose(joints[3], joints[2], atol=1e-6)


def test_drop_counts_come_from_the_last_diagnostics_by_reason():
    from types import SimpleNamespace

    from occ_tools.pipeline.outputs import drop_counts

    recorder = SimpleNamespace(
        fusion_diag={1: {'rejected_images': '1', 'sync_drops_late': '0'},
                     3: {'rejected_images': '4', 'sync_drops_late': '2', 'lost_by_middleware': '7',
                         'sets_too_few_cameras': '1', 'state': 'running', 'fusion_ms': '3.2'}},
        tracker_diag={3: {'bad_inputs': '2', 'fit_quality': '0.9'}})
    assert drop_counts(recorder) == {
        'fusion': {'rejected_images': 4, 'sync_drops_late': 2, 'lost_by_middleware': 7,
                   'sets_too_few_cameras': 1},
        'tracker': {'bad_inputs': 2}}
    assert drop_counts(SimpleNamespace(fusion_diag={}, tracker_diag={})) == {
        'fusion': {}, 'tracker': {}}
