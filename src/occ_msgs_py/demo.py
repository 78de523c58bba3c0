"""``occ-mocap demo``: the main job on an embedded default, from nothing to numbers.

1. writes the procedural walk (:mod:`occ_msgs_py.procedural_motion`) as BVH, unless
   ``--motion`` names another file;
2. synthesises an eight-camera sequence with ground truth from it (``occ-synth``);
3. converts it to a bag (``occ-replay convert``);
4. replays the bag onto ROS topics while a probe counts the images arriving on every camera
   topic.

Generated files are kept under ``--out`` (default ``bags/``) and reused on the next run; pass
``--fresh`` to regenerate. Every step is the same console script a user would run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from occ_msgs_py import topics

BIN = Path(sys.executable).parent


def _run(cmd, **kw):
    print('$ ' + ' '.join(str(c) for c in cmd), flush=True)
    subprocess.run([str(c) for c in cmd], check=True, **kw)


def _tool(name: str) -> str:
    path = BIN / name
    return str(path) if path.exists() else name


def prepare(out: Path, frames: int, cameras: int, motion: Path | None, preset: str,
            fresh: bool) -> tuple[Path, Path]:
    """Sequence and bag for the demo, generated once and reused."""
    from occ_msgs_py.procedural_motion import write_walk_bvh

    seq_dir = out / 'demo_seq'
    bag_dir = out / 'demo'
    if fresh:
        shutil.rmtree(seq_dir, ignore_errors=True)
        shutil.rmtree(bag_dir, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    if not seq_dir.exists():
        if motion is None:
            motion = write_walk_bvh(out / 'demo_walk.bvh', seconds=max(4.0, frames / 25 + 1))
        _run([_tool('occ-synth'), seq_dir, '--motion', motion, '--frames', frames,
              '--cameras', cameras, '--preset', preset, '--seed', 1])
    if not bag_dir.exists():
        _run([_tool('occ-replay'), 'convert', seq_dir, bag_dir])
    return seq_dir, bag_dir


def probe_playback(bag_dir: Path, cameras: int, timeout: float = 120.0) -> dict[str, int]:
    """Play the bag in another process and count the images arriving per topic here.

    The probe subscribes raw (no deserialisation) and reliably, so that what it counts is what
    the transport delivered, not what a slow Python callback kept up with.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    names = [topics.image_topic(k) for k in range(cameras)]
    names += [topics.background_topic(k) for k in range(cameras)]
    counts = dict.fromkeys(names, 0)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('occ_demo_probe', context=context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    for name in names:
        node.create_subscription(Image, name,
                                 lambda _m, name=name: counts.__setitem__(name, counts[name] + 1),
                                 qos, raw=True)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    cmd = [_tool('occ-replay'), 'play', str(bag_dir), '--wait-subscribers', '20', '--reliable']
    print('$ ' + ' '.join(cmd), flush=True)
    proc = subprocess.Popen(cmd, env=dict(os.environ))
    try:
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return counts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='occ-mocap demo', description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, default=Path('bags'))
    parser.add_argument('--frames', type=int, default=50)
    parser.add_argument('--cameras', type=int, default=topics.DEFAULT_NUM_CAMERAS)
    parser.add_argument('--motion', type=Path, default=None,
                        help='BVH file (default: the embedded procedural walk)')
    parser.add_argument('--preset', choices=('clean', 'hard'), default='clean')
    parser.add_argument('--fresh', action='store_true', help='regenerate sequence and bag')
    args = parser.parse_args(argv)
    if args.motion is not None and not args.motion.is_file():
        print(f'occ-mocap demo: --motion {args.motion}: no such file', file=sys.stderr)
        return 2
    seq_dir, bag_dir = prepare(args.out, args.frames, args.cameras, args.motion, args.preset,
                               args.fresh)
    _run([_tool('occ-replay'), 'info', bag_dir])
    counts = probe_playback(bag_dir, args.cameras)
    from occ_msgs_py.bagio import bag_info

    expected = {t.name: t.count for t in bag_info(bag_dir).topics}
    print('\nimages received per topic (received / in the bag):')
    for name, n in counts.items():
        print(f'  {name}: {n} / {expected.get(name, 0)}')
    ok = all(n == expected.get(name, 0) for name, n in counts.items())
    print(f'\nsequence: {seq_dir}\nbag:      {bag_dir}')
    print('demo: OK, every image of every camera arrived' if ok else
          'demo: FAILED, some images did not arrive')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
