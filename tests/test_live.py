"""The README's live recipe, as written: ``occ-fusion`` and ``blob-tracker`` started by hand
with the params file, then ``occ-replay play BAG --rate R`` (best effort, not paced). On a
machine slower than the rate the nodes work on the newest frame and count what they skip: every
frame of the bag is either processed (joint states out) or counted by a node as not processed.
The rate is 2.5 times real time so that this machine is too slow for it (tiny images, so the
test stays short): the accounting, not the speed, is what is checked."""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from occ_msgs_py import topics

VENV_BIN = Path(sys.executable).parent
CAMERAS = 4
FRAMES = 100
RATE = 2.5


@pytest.fixture(scope='module')
def live_bag(tmp_path_factory):
    from test_offline import synth_bag

    return synth_bag(tmp_path_factory.mktemp('live'), CAMERAS, FRAMES)[1]


@pytest.mark.ros
def test_the_live_recipe_poses_or_counts_every_frame(live_bag, tmp_path, ros_domain_id):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from occ_tools.pipeline.recorder import OutputRecorder
    from occ_tools.pipeline.run import bag_frame_stamps, live_accounting
    from test_offline import small_params

    stamps, _ = bag_frame_stamps(live_bag)
    assert len(stamps) == FRAMES
    params = small_params(tmp_path / 'params.yaml', cameras=CAMERAS, background_frames=3)
    logs = {name: open(tmp_path / f'{name}.log', 'w') for name in ('occ-fusion', 'blob-tracker',
                                                                   'occ-replay')}
    procs = {}
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    probe = rclpy.create_node('live_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    recorder = OutputRecorder(probe, None)

    def spin_until(predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not predicate():
            for name, proc in procs.items():
                assert proc.poll() is None or name == 'occ-replay', (
                    f'{name} exited: ' + (tmp_path / f'{name}.log').read_text()[-3000:])
            executor.spin_once(timeout_sec=0.05)
        return predicate()

    try:
        # 1. the nodes, as the README starts them
        for name in ('occ-fusion', 'blob-tracker'):
            procs[name] = subprocess.Popen(
                [str(VENV_BIN / name), '--ros-args', '--params-file', str(params)],
                stdout=logs[name], stderr=subprocess.STDOUT)
        assert spin_until(lambda: probe.count_publishers(topics.JOINT_STATES_TOPIC)
                          and probe.count_publishers(topics.OCCUPANCY_POINTS_TOPIC), 60)
        # 2. the player, live: real-time pacing by the bag's clock, best effort, no --reliable
        procs['occ-replay'] = subprocess.Popen(
            [str(VENV_BIN / 'occ-replay'), 'play', str(live_bag), '--rate', str(RATE)],
            stdout=logs['occ-replay'], stderr=subprocess.STDOUT)
        assert spin_until(lambda: procs['occ-replay'].poll() is not None, 120)
        assert procs['occ-replay'].returncode == 0, (tmp_path / 'occ-replay.log').read_text()

        # 3. wait for the nodes to finish what they took (bounded)
        def settled():
            return live_accounting(stamps, recorder)['frames_unaccounted'] <= 0

        spin_until(settled, 30)
        spin_until(lambda: False, 0.5)       # diagnostics that may still come
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(2)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        for f in logs.values():
            f.close()
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    fusion_log = (tmp_path / 'occ-fusion.log').read_text()
    live = live_accounting(stamps, recorder)
    print(json.dumps(live))
    # every frame processed or counted as not processed, and none counted twice
    assert live['frames_unaccounted'] == 0, (json.dumps(live), fusion_log[-3000:])
    assert live['frames_processed'] >= 1, live
    # what the nodes counted agrees with what came out of them
    assert live['tracker']['frames'] == live['frames_processed']
    assert live['fusion']['sets_fused'] == (live['tracker']['frames']
                                            + live['tracker']['frames_skipped'])
    # the backgrounds were learned from every background frame, not a partial set
    assert 'only' not in fusion_log and 'background learned from 3 frames' in fusion_log
