"""The graph split over two hosts through DDS, nothing home-made.

Two network namespaces joined by a veth pair stand for two machines: host A plays a bag (the
cameras), host B runs occ-fusion, blob-tracker and a probe. Fast DDS discovers across the link
(ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET) and carries the images over UDP (FASTDDS_BUILTIN_TRANSPORTS
=UDPv4: the two namespaces share /dev/shm, and shared memory would hide the network). The probe
counts what arrives and the bytes the link received. Everything stays inside namespaces this
test makes: the link's addresses exist nowhere else.

The probe on host B says when it knows the nodes' publishers, and only then does host A play:
before, the probe missed the first outputs in most runs (clouds or joint states published
before its readers had matched them: volatile, never sent again), which kept this test out of
``make test``. The nodes keep every frame (``skip_stale: false``): the player is not paced.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from occ_fusion.toy_scene import make_toy_scene
from test_fusion_node import CONFIDENT_FUSION, GRID, write_toy_bag

VENV_BIN = Path(sys.executable).parent
FRAMES = 6
#: host A's and host B's ends of the link (a /30 of their own)
HOSTS = {'a': ('occ_va', '10.254.0.1/30'), 'b': ('occ_vb', '10.254.0.2/30')}

PROBE = textwrap.dedent("""
    import json, subprocess, sys, time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState, PointCloud2
    from occ_msgs_py.node_util import reliable_qos
    frames, dev = int(sys.argv[1]), sys.argv[2]
    last = [0]
    def rx():
        # the link goes when host A ends: keep the last count read
        out = subprocess.run(['ip', '-s', '-j', 'link', 'show', dev], capture_output=True,
                             text=True).stdout
        if out.strip():
            last[0] = json.loads(out)[0]['stats64']['rx']['bytes']
        return last[0]
    rclpy.init()
    node = rclpy.create_node('host_b_probe')
    joints, clouds = [], []
    node.create_subscription(JointState, '/joint_states',
                             lambda m: joints.append(m.header.stamp.sec * 10**9
                                                     + m.header.stamp.nanosec), reliable_qos(50))
    node.create_subscription(PointCloud2, '/occupancy/points', clouds.append, reliable_qos(50))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    # ready once the nodes' publishers are known here, and a moment more for the readers to
    # match them: the test starts the player only then (the clouds of the first frames would
    # otherwise go out before this probe listens: volatile, they are not sent again)
    t_wait = time.monotonic()
    while time.monotonic() - t_wait < 90 and not (node.count_publishers('/occupancy/points')
                                                   and node.count_publishers('/joint_states')):
        ex.spin_once(timeout_sec=0.05)
    t_more = time.monotonic()
    while time.monotonic() - t_more < 1.0:
        ex.spin_once(timeout_sec=0.05)
    print('probe ready', flush=True)
    start = rx()
    t0, first = time.monotonic(), None
    while time.monotonic() - t0 < 150 and len(set(joints)) < frames:   # JIT on a cold cache
        ex.spin_once(timeout_sec=0.05)
        rx()
        if clouds and first is None:
            first = time.monotonic()
    print(json.dumps({'joint_states': sorted(set(joints)), 'clouds': len(clouds),
                      'rx_bytes': rx() - start}), flush=True)
""")


def _host(name: str, cmd: list[str], env: dict) -> subprocess.Popen:
    """A process in a network namespace of its own, which waits for its end of the link."""
    dev, addr = HOSTS[name]
    # start only once the link is up at both ends (LOWER_UP): DDS joins its multicast groups
    # when a participant is made, and a participant made on a link without carrier may never
    # hear the others
    setup = (f'while ! ip link show {dev} >/dev/null 2>&1; do sleep 0.05; done; '
             f'ip addr add {addr} dev {dev} && ip link set {dev} up && ip link set lo up && '
             f'ip route add 224.0.0.0/4 dev {dev} && '
             f'while ! ip link show {dev} | grep -q LOWER_UP; do sleep 0.05; done; exec "$@"')
    # a session of its own: the cleanup kills the nodes with the shell (an orphaned node would
    # hold the output pipe open, and reading the host's output would never end)
    return subprocess.Popen(['unshare', '-n', 'bash', '-c', setup, name, *cmd], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _kill_host(p: subprocess.Popen, read: bool = True) -> str:
    """Kill a host's shell and everything it started; the rest of its output (``read``; else
    another thread reads it)."""
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    if not read:
        p.wait(timeout=30)
        return ''
    return p.communicate(timeout=30)[0] or ''


@pytest.mark.ros
@pytest.mark.two_hosts
def test_fusion_and_tracker_on_host_b_get_the_cameras_of_host_a(tmp_path, ros_domain_id):
    if os.geteuid() != 0 or not shutil.which('unshare') or not shutil.which('ip'):
        pytest.skip('needs root, unshare and ip to make network namespaces')
    if subprocess.run(['unshare', '-n', 'true']).returncode != 0:
        pytest.skip('unshare -n does not work here')
    rng = np.random.default_rng(11)
    scene = make_toy_scene(rng, num_cameras=3, width=160, height=120)
    bag = tmp_path / 'toy'
    stamps = write_toy_bag(bag, scene, rng, frames=FRAMES)
    params = tmp_path / 'params.yaml'
    # reliable images, as the lossless recipe: best-effort UDP fragments get lost on a busy link
    # the player is not paced: every frame is kept (skip_stale false), not just the newest
    fusion = {'image_topics': [f'cam{i}/image_raw' for i in range(3)], 'background_frames': 3,
              'reliable_images': True, 'skip_stale': False,
              'camera_timeout': 5.0, **GRID,       # a busy link must not look like a dead camera
              'fusion': {k.split('.')[1]: v for k, v in CONFIDENT_FUSION.items()}}
    params.write_text(yaml.safe_dump({
        'occ_fusion': {'ros__parameters': fusion},
        'blob_tracker': {'ros__parameters': {'skip_stale': False,
                                             'tracker': {'voxel_size_m': 0.1}}}}))
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id), FASTDDS_BUILTIN_TRANSPORTS='UDPv4',
               ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    (tmp_path / 'probe.py').write_text(PROBE)
    for _attempt in range(2):
        result, out_a, out_b = _exchange(tmp_path, bag, params, env)
        # on a heavily loaded machine DDS discovery inside host B was seen to miss the probe
        # altogether (nothing at all received, though the nodes worked): one more try then
        if result is None or result['clouds'] or result['joint_states']:
            break
    assert result is not None, out_b[-3000:] + out_a[-2000:]
    lines = [line for line in out_b.splitlines() if line.startswith('{')]
    assert lines, out_b[-3000:] + out_a[-2000:]
    result = json.loads(lines[-1])
    assert 'player exit 0' in out_a, out_a
    # every frame crossed the link, was fused and tracked on host B
    assert result['joint_states'] == stamps and result['clouds'] >= 1, (result, out_b)
    # and it came over the network: at least the frames' pixels (3 x 160 x 120 rgb8 each)
    pixels = (FRAMES + 3) * 3 * 160 * 120 * 3
    assert result['rx_bytes'] > pixels, result
    print(f'link received {result["rx_bytes"]} bytes for {FRAMES} frames + 3 background '
          f'frames of 3 cameras 160x120 rgb8 ({pixels} bytes of pixels)')


def _exchange(tmp_path, bag, params, env):
    """Host B: the nodes and the probe; host A: the player; the link between them. Returns the
    probe's counts (None if it printed none) and both hosts' output."""
    host_b = _host('b', ['bash', '-c',
                         f'{VENV_BIN}/occ-fusion --ros-args --params-file {params} & '
                         f'{VENV_BIN}/blob-tracker --ros-args --params-file {params} & '
                         f'{sys.executable} {tmp_path}/probe.py {FRAMES} {HOSTS["b"][0]}; '
                         'kill -INT %1 %2; wait'], env)
    # host A stays up after playing: its end of the link (and so the link) goes with it, and
    # host B's processes talk to each other over the link's address too
    go = tmp_path / 'go'
    go.unlink(missing_ok=True)
    host_a = _host('a', ['bash', '-c', f'while [ ! -e {go} ]; do sleep 0.1; done; '
                         f'{VENV_BIN}/occ-replay play {bag} --reliable '
                         '--wait-subscribers 60; echo "player exit $?"; exec sleep 250'], env)
    lines_b = []
    ready = threading.Event()

    def read_b():
        for line in host_b.stdout:
            lines_b.append(line)
            if line.startswith('probe ready'):
                ready.set()

    reader = threading.Thread(target=read_b, daemon=True)
    try:
        subprocess.run(['ip', 'link', 'add', HOSTS['a'][0], 'type', 'veth', 'peer', 'name',
                        HOSTS['b'][0]], check=True)
        subprocess.run(['ip', 'link', 'set', HOSTS['a'][0], 'netns', str(host_a.pid)], check=True)
        subprocess.run(['ip', 'link', 'set', HOSTS['b'][0], 'netns', str(host_b.pid)], check=True)
        reader.start()
        ready.wait(120)        # the probe on host B listens to the nodes: play (or give up)
        go.touch()
        try:        # the probe gives up after 90 s without the nodes and 150 s without poses
            host_b.wait(timeout=300)
        except subprocess.TimeoutExpired:
            _kill_host(host_b, read=False)
            lines_b.append('host B did not finish within 300 s: killed\n')
        reader.join(timeout=10)
        out_b = ''.join(lines_b)
        lines_a = []
        deadline = time.monotonic() + 30      # the player may still be flushing
        for line in host_a.stdout:
            lines_a.append(line)
            if line.startswith('player exit') or time.monotonic() > deadline:
                break
        out_a = ''.join(lines_a) + _kill_host(host_a)
    finally:
        for p in (host_a, host_b):
            if p.poll() is None:
                _kill_host(p, read=p is host_a)

    lines = [line for line in out_b.splitlines() if line.startswith('{')]
    return (json.loads(lines[-1]) if lines else None), out_a, out_b
