"""Soak (``make test-soak``, not in ``make test``): the graph on a bag played in a loop faster
than real time for ``OCC_SOAK_S`` seconds (default 120), one camera unplugged and plugged back
(``occ-replay play --unplug``) in the first half, the fusion node killed (SIGINT) and started
again half way. Checks: every pose comes from a grid fused from at least ``min_cameras``
cameras (the fusion's diagnostics and the cloud's own ``cameras`` field, which the tracker
checks too), the unplugged camera is seen absent and taken back, the tracker accounts for
every cloud it got (tracked, skipped or refused; the probe's count exceeds it by at most the
clouds of the seconds in which the tracker re-discovers the restarted fusion), no node's memory
grows after the warm-up,
and both nodes end cleanly. Prints its figures."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from occ_msgs_py import topics

VENV_BIN = Path(sys.executable).parent
CAMERAS = 8
SOAK_S = float(os.environ.get('OCC_SOAK_S', '120'))


def rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f'no VmRSS for {pid}')


@pytest.mark.ros
@pytest.mark.soak
def test_the_graph_survives_a_looping_flood_and_a_fusion_restart(tmp_path, ros_domain_id):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState, PointCloud2

    from occ_msgs_py.conversions import pointcloud2_to_array, stamp_to_ns
    from occ_msgs_py.node_util import reliable_qos
    from test_offline import small_params, synth_bag

    _seq, bag = synth_bag(tmp_path, CAMERAS, 50, width=320, height=240)
    # 8 cameras at 320x240 and 2 cm voxels: a rig the tracker finds the person in (the
    # devloop: 34 mm on this walk)
    params = small_params(tmp_path / 'params.yaml', cameras=CAMERAS, background_frames=3,
                          voxel=0.02)
    min_cameras = (CAMERAS + 1) // 2
    # the tracker holds grids to the fusion's own threshold
    data = yaml.safe_load(params.read_text())
    data['blob_tracker']['ros__parameters']['min_cameras'] = min_cameras
    params.write_text(yaml.safe_dump(data))
    # cam3 unplugged from 20 % to 35 % of the run (the bag plays at 2x: playback seconds)
    rate = 2.0
    unplug = (3, 0.2 * SOAK_S * rate, 0.35 * SOAK_S * rate)

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    probe = rclpy.create_node('soak_probe', context=context)
    poses, empty, clouds = [], [0], [0]
    fused_with: dict[int, int] = {}      # stamp -> cameras fused (from the fusion diagnostics)
    cloud_views: dict[int, int] = {}     # stamp -> most cameras seeing a voxel (the cloud's own)
    absent_seen: set[str] = set()
    tracker_counts = {}

    def on_joints(msg):
        if msg.name:
            poses.append(stamp_to_ns(msg.header.stamp))
        else:
            empty[0] += 1

    # the probe and the tracker each match the restarted fusion's publishers in their own time:
    # the newest stamp the probe had from the old fusion, the first it has from the new one
    restart_gap = [None, None]

    def heard_fusion(stamp):
        if restart_window[0] is not None and restart_gap[1] is None:
            restart_gap[1] = stamp

    def on_fusion_diag(msg):
        values = {kv.key: kv.value for kv in msg.status[0].values}
        heard_fusion(stamp_to_ns(msg.header.stamp))
        if values.get('state') == 'running' and values.get('cameras_fused'):
            fused_with[stamp_to_ns(msg.header.stamp)] = len(values['cameras_fused'].split(','))
            last_fused[0] = values['cameras_fused']
        absent_seen.update(c for c in values.get('cameras_absent', '').split(',') if c)

    last_fused = ['']

    def on_cloud(msg):
        clouds[0] += 1
        heard_fusion(stamp_to_ns(msg.header.stamp))
        views = pointcloud2_to_array(msg)['cameras']
        if views.size:
            cloud_views[stamp_to_ns(msg.header.stamp)] = int(views.max())

    def on_tracker_diag(msg):
        tracker_counts.update({kv.key: kv.value for kv in msg.status[0].values})

    probe.create_subscription(JointState, topics.JOINT_STATES_TOPIC, on_joints, reliable_qos(50))
    probe.create_subscription(PointCloud2, topics.OCCUPANCY_POINTS_TOPIC, on_cloud,
                              reliable_qos(50))
    probe.create_subscription(DiagnosticArray, topics.FUSION_DIAGNOSTICS_TOPIC, on_fusion_diag,
                              reliable_qos(50))
    probe.create_subscription(DiagnosticArray, topics.TRACKER_DIAGNOSTICS_TOPIC,
                              on_tracker_diag, reliable_qos(50))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    procs, logs = {}, []

    def start(name, cmd):
        log = open(tmp_path / f'{name}-{len(logs)}.log', 'w')
        logs.append(log)
        procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)

    def spin_for(seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)

    def node_cmd(name):
        return [str(VENV_BIN / name), '--ros-args', '--params-file', str(params)]

    rss = {'blob-tracker': [], 'occ-fusion': []}
    codes = {}
    restart_window = [None, None]     # clouds the probe had when the new fusion started, 5 s on
    try:
        start('occ-fusion', node_cmd('occ-fusion'))
        start('blob-tracker', node_cmd('blob-tracker'))
        spin_for(3.0)
        start('occ-replay', [str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--rate',
                             str(rate), '--loop', '--unplug',
                             f'cam{unplug[0]}:{unplug[1]:.1f}:{unplug[2]:.1f}'])
        t0 = time.monotonic()
        restarted = False
        while time.monotonic() - t0 < SOAK_S:
            spin_for(5.0)
            for name in ('occ-fusion', 'blob-tracker', 'occ-replay'):
                assert procs[name].poll() is None, f'{name} died: see {tmp_path}'
            for name in rss:
                rss[name].append((time.monotonic() - t0, restarted, rss_mb(procs[name].pid)))
            if restarted and restart_window[1] is None:
                restart_window[1] = clouds[0]      # one 5 s step after the new fusion began
            if not restarted and time.monotonic() - t0 > SOAK_S / 2:
                procs['occ-fusion'].send_signal(2)
                codes['occ-fusion (killed)'] = procs['occ-fusion'].wait(timeout=20)
                spin_for(0.5)            # what the old fusion sent before it ended
                restart_gap[0] = max([*fused_with, *cloud_views], default=0)
                restart_window[0] = clouds[0]
                start('occ-fusion', node_cmd('occ-fusion'))
                restarted = True
        procs['occ-replay'].send_signal(2)
        procs['occ-replay'].wait(timeout=20)
        spin_for(3.0)
    finally:
        for name, proc in procs.items():
            if proc.poll() is None:
                proc.send_signal(2)
                try:
                    codes[name] = proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    codes[name] = 'killed'
        for log in logs:
            log.close()
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)

    def growth(name, restarted):
        # after the warm-up (the first third of that life), the largest rise of RSS
        samples = [mb for _t, r, mb in rss[name] if r == restarted]
        steady = samples[len(samples) // 3:]
        return max(steady) - steady[0] if len(steady) > 1 else 0.0

    figures = {
        'seconds': SOAK_S, 'poses': len(poses), 'empty_joint_states': empty[0],
        'clouds': clouds[0], 'tracker': {k: tracker_counts.get(k) for k in
                                         ('frames', 'frames_skipped', 'frames_lost',
                                          'grids_too_few_cameras')},
        'unplugged': f'cam{unplug[0]} {unplug[1]:.0f}..{unplug[2]:.0f} s of playback',
        'cameras_seen_absent': sorted(absent_seen),
        'rss_mb_end': {name: round(v[-1][2], 1) for name, v in rss.items()},
        'rss_growth_after_warmup_mb': {'blob-tracker': round(growth('blob-tracker', True)
                                                             + growth('blob-tracker', False), 1),
                                       'occ-fusion (second life)': round(
                                           growth('occ-fusion', True), 1)},
        'exit_codes': codes,
    }
    figures['clouds_not_reaching_the_tracker'] = clouds[0] - sum(
        int(float(tracker_counts.get(k, 0))) for k in
        ('frames', 'frames_skipped', 'grids_too_few_cameras'))
    figures['clouds_in_the_5_s_after_the_restart'] = (
        None if restart_window[1] is None else restart_window[1] - restart_window[0])
    print('soak:', json.dumps(figures))
    assert poses, figures
    # every pose from a grid of at least min_cameras cameras (none from a thinned set), by the
    # fusion's diagnostics and by the cloud's own field; a pose whose diagnostics or cloud the
    # probe did not get (the fusion killed between its cloud and its diagnostics) is judged by
    # the other, and none may lack both
    thin = [s for s in poses if s in fused_with and fused_with[s] < min_cameras]
    assert not thin, (thin[:5], figures)
    thin = [s for s in poses if s in cloud_views and cloud_views[s] < min_cameras]
    assert not thin, (thin[:5], figures)
    unknown = [s for s in poses if s not in fused_with and s not in cloud_views]
    # the tracker may have matched the restarted fusion before this probe did: the poses of
    # the frames between the old fusion's last message here and the new one's first cannot be
    # judged here (counted); every other pose must be
    unjudged = [s for s in unknown if None not in restart_gap
                and restart_gap[0] < s < restart_gap[1]]
    figures['poses_before_the_probe_heard_the_restarted_fusion'] = len(unjudged)
    assert not set(unknown) - set(unjudged), (unknown[:5], restart_gap, figures)
    # the unplugged camera was seen gone, and was fused again once back
    assert f'cam{unplug[0]}' in absent_seen, figures
    assert f'cam{unplug[0]}' in last_fused[0].split(','), (last_fused, figures)
    # every cloud the tracker received is tracked (a joint state each: a pose or "no
    # person"), refused (a "no person" joint state too) or counted as skipped
    frames = int(float(tracker_counts['frames']))
    skipped = int(float(tracker_counts['frames_skipped']))
    refused = int(float(tracker_counts['grids_too_few_cameras']))
    assert frames + refused == len(poses) + empty[0]
    # The probe may hear the restarted fusion's first clouds before the tracker has matched
    # the new publisher (volatile: those are never sent to it), or the tracker before the
    # probe: the two counts may differ, either way, by no more than the probe got in the 5 s
    # after the restart.
    accounted = frames + refused + skipped
    if restart_window[1] is not None:
        assert abs(clouds[0] - accounted) <= restart_window[1] - restart_window[0], figures
    else:
        assert accounted == clouds[0], figures
    # memory flat after the warm-up: a leak of a frame's data per frame would be far more
    for name, mb in figures['rss_growth_after_warmup_mb'].items():
        assert mb < 30, (name, rss, figures)
    assert all(c in (0, -2, 130) for c in codes.values()), codes
