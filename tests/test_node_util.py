"""occ_msgs_py.node_util.spin: a SIGINT ends the nodes' spin even when rclpy's wake-up is lost."""

import os
import subprocess
import sys
import time

import pytest

# A node spinning with Python's own SIGINT handler in place of rclpy's: the signal is noted,
# nothing wakes the executor. The script prints when the spin ended and how.
SCRIPT = r"""
import signal, sys, time
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from occ_msgs_py.node_util import spin

if sys.argv[2] == 'ignored':        # as in a background job: Python never sees a SIGINT
    signal.signal(signal.SIGINT, signal.SIG_IGN)
rclpy.init()
executor = SingleThreadedExecutor()
node = rclpy.create_node('spin_probe')
if sys.argv[2] == 'python':         # Python's own handler in place of rclpy's
    signal.signal(signal.SIGINT, signal.default_int_handler)
print('spinning', flush=True)
try:
    if sys.argv[1] == 'rclpy':
        rclpy.spin(node, executor)
    else:
        spin(node, executor)
    print('returned', flush=True)
except KeyboardInterrupt:
    print('KeyboardInterrupt', flush=True)
except ExternalShutdownException:    # the nodes' main() takes it as the end of the spin
    print('returned', flush=True)
"""


def _stop_after_sigint(which: str, wait_s: float, handler: str = 'python',
                       delay_s: float = 0.3) -> tuple[bool, str, int | None]:
    """(ended within ``wait_s`` of a SIGINT, what it printed, its exit code)."""
    proc = subprocess.Popen([sys.executable, '-c', SCRIPT, which, handler],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ))
    try:
        assert proc.stdout.readline().strip() == 'spinning'
        time.sleep(delay_s)
        proc.send_signal(2)
        try:
            proc.wait(timeout=wait_s)
            ended = True
        except subprocess.TimeoutExpired:
            ended = False
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return ended, proc.stdout.read(), proc.returncode


@pytest.mark.ros
def test_a_sigint_that_does_not_wake_the_executor_still_ends_the_spin(ros_domain_id):
    ended, out, _ = _stop_after_sigint('ours', 3.0)
    assert ended and 'KeyboardInterrupt' in out, out
    # the premise: rclpy's own spin stays in rcl_wait (a note if a later rclpy fixes it)
    rclpy_ended, _, _ = _stop_after_sigint('rclpy', 1.5)
    if rclpy_ended:
        print('rclpy.spin ended on this SIGINT too: the premise of node_util.spin is gone')


@pytest.mark.ros
@pytest.mark.parametrize('delay_s', [0.0, 0.01, 0.05, 0.1, 0.3])
def test_with_sigint_ignored_by_python_the_spin_ends_cleanly(ros_domain_id, delay_s):
    """A node started from a background job (SIGINT ignored, so Python raises no
    KeyboardInterrupt): rclpy's handler shuts the context down on a thread of its own, and a
    wait set the executor builds at that moment fails (RCLError; the tracker node exited with
    status 1 so, 2 times in 12). The spin ends, and the process exits 0. (A race: without the
    handling, 1 of these 15 cases failed over three runs.)"""
    ended, out, code = _stop_after_sigint('ours', 5.0, handler='ignored', delay_s=delay_s)
    assert ended and code == 0 and 'returned' in out, out
