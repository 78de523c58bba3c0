"""The repository as a ROS 2 workspace: colcon builds the five ament_python packages, the ament
index lists them, and a node starts from the install space the way ``ros2 run`` finds it
(``<prefix>/lib/<package>/<executable>``, prefix from the ament index)."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
PACKAGES = ('occ_msgs_py', 'occ_fusion', 'skeleton_ik', 'blob_tracker', 'occ_tools')
EXECUTABLES = {'occ_fusion': ['occ_fusion_node'], 'blob_tracker': ['blob_tracker_node'],
               'occ_tools': ['occ_mocap', 'occ_replay', 'occ_synth']}


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    colcon = shutil.which('colcon', path=str(VENV_BIN))
    if colcon is None:
        pytest.skip('colcon is not installed in this environment (pip install colcon-core '
                    'colcon-ros ros-jazzy-ament-package)')
    ws = tmp_path_factory.mktemp('ws')
    proc = subprocess.run([colcon, '--log-base', str(ws / 'log'), 'build', '--base-paths',
                           str(ROOT / 'src'), '--build-base', str(ws / 'build'),
                           '--install-base', str(ws / 'install')],
                          cwd=ws, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return ws / 'install'


def install_env(install: Path) -> dict:
    """What ``source install/setup.sh`` gives: the ament prefixes and the packages' Python."""
    prefixes = [str(install / p) for p in PACKAGES]
    site = [str(install / p / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}'
                / 'site-packages') for p in PACKAGES]
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes + [env.get('AMENT_PREFIX_PATH', '')])
    env['PYTHONPATH'] = os.pathsep.join(site + [env.get('PYTHONPATH', '')])
    return env


def test_colcon_builds_every_package_into_the_ament_index(workspace):
    for package in PACKAGES:
        marker = workspace / package / 'share' / 'ament_index' / 'resource_index' / 'packages'
        assert (marker / package).is_file(), package
        assert (workspace / package / 'share' / package / 'package.xml').is_file()
        for exe in EXECUTABLES.get(package, []):
            assert os.access(workspace / package / 'lib' / package / exe, os.X_OK), exe
    # the default skeleton model ships inside skeleton_ik
    assert list((workspace / 'skeleton_ik').rglob('models/default_adult.yaml'))
    # the colcon build script is not part of the installed package
    assert not list((workspace / 'occ_fusion').rglob('occ_fusion/setup.py'))


@pytest.mark.ros
def test_a_node_starts_from_the_install_space(workspace, ros_domain_id):
    env = install_env(workspace)
    env['ROS_DOMAIN_ID'] = str(ros_domain_id)
    where = subprocess.run(
        [sys.executable, '-c',
         'from ament_index_python.packages import get_package_prefix; import blob_tracker; '
         "print(get_package_prefix('blob_tracker')); print(blob_tracker.__file__)"],
        env=env, capture_output=True, text=True, check=True).stdout.split()
    prefix, module = Path(where[0]), Path(where[1])
    assert prefix == workspace / 'blob_tracker'
    assert workspace in module.parents          # imported from the install space, not src/
    exe = prefix / 'lib' / 'blob_tracker' / 'blob_tracker_node'
    proc = subprocess.Popen([str(exe), '--ros-args', '-p', 'tracker.voxel_size_m:=0.04'],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        out = ''
        while time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
            out += line
            if 'tracking' in line and '/joint_states' in line:   # its start-up line
                break
        assert proc.poll() is None, out
        assert '/joint_states' in out, out
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert proc.returncode == 0, out
