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
from rclpy.executors import SingleThreadedExecutor

from occ_msgs_py.node_util import spin

rclpy.init()
executor = SingleThreadedExecutor()
node = rclpy.create_node('spin_probe')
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
"""


def _stop_after_sigint(which: str, wait_s: float) -> tuple[bool, str]:
    """(ended within ``wait_s`` of a SIGINT, what it printed)."""
    proc = subprocess.Popen([sys.executable, '-c', SCRIPT, which], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    try:
        assert proc.stdout.readline().strip() == 'spinning'
        time.sleep(0.3)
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
    return ended, proc.stdout.read()


@pytest.mark.ros
def test_a_sigint_that_does_not_wake_the_executor_still_ends_the_spin(ros_domain_id):
    ended, out = _stop_after_sigint('ours', 3.0)
    assert ended and 'KeyboardInterrupt' in out, out
    # the premise: rclpy's own spin stays in rcl_wait (a note if a later rclpy fixes it)
    rclpy_ended, _ = _stop_after_sigint('rclpy', 1.5)
    if rclpy_ended:
        print('rclpy.spin ended on this SIGINT too: the premise of node_util.spin is gone')
