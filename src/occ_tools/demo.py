"""``occ-mocap demo``: the main job on an embedded default, from nothing to numbers.

1. writes the procedural walk (:mod:`occ_tools.synth.procedural_motion`) as BVH, unless
   ``--motion`` names another file;
2. synthesises an eight-camera sequence with ground truth from it (``occ-synth``);
3. converts it to a bag (``occ-replay convert``);
4. runs the pipeline on it (``occ-mocap run``: occ-fusion and blob-tracker as processes, the
   bag replayed paced, every output recorded to ``output.mcap``, ``keypoints.trc``,
   ``summary.json``);
5. evaluates the result against the ground truth (``occ-mocap eval``: MPJPE, PCK, a plot);
6. draws the tracked skeleton over the eight images of the middle frame (``occ-mocap overlay``,
   ``overlay.png``);
7. prints MPJPE and frames per second and where the outputs are.

``--probe-only`` replaces steps 4-7 by a replay during which a probe counts the images arriving on
every camera topic (the transport check of the foundation). Generated files are kept under
``--out`` (default ``bags/``) and reused on the next run; pass ``--fresh`` to regenerate. Every
step is the same console script a user would run.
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
from occ_msgs_py.node_util import reliable_qos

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
    from occ_tools.synth.procedural_motion import write_walk_bvh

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
    from sensor_msgs.msg import Image

    names = [topics.image_topic(k) for k in range(cameras)]
    names += [topics.background_topic(k) for k in range(cameras)]
    counts = dict.fromkeys(names, 0)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('occ_demo_probe', context=context)
    qos = reliable_qos(100)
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


def run_pipeline(bag_dir: Path, seq_dir: Path, out_dir: Path) -> int:
    """``occ-mocap run``, ``occ-mocap eval``, ``occ-mocap overlay`` of the middle frame; print
    the headline figures."""
    import json

    # the demo's own output folder: each demo replaces the last one's (once complete)
    _run([_tool('occ-mocap'), 'run', bag_dir, '--out', out_dir, '--force'])
    result = subprocess.run([_tool('occ-mocap'), 'eval', str(out_dir), str(seq_dir), '--json'],
                            check=True, capture_output=True, text=True)
    ev = json.loads(result.stdout)
    summary = json.loads((out_dir / 'summary.json').read_text())
    _run([_tool('occ-mocap'), 'overlay', out_dir, bag_dir, '--frame',
          summary['frames_in'] // 2, '--png', out_dir / 'overlay.png'])
    print('\n== occ-mocap demo ==')
    print(f'frames:            {summary["frames_out"]} of {summary["frames_in"]} with a pose, '
          f'{ev["lost_frames"] * 100:.0f} % lost')
    print(f'MPJPE:             {ev["mpjpe_mm"]:.1f} mm over the 15 keypoints '
          f'(PCK@50 mm {ev["pck50"]:.2f}, PCK@100 mm {ev["pck100"]:.2f})')
    print(f'speed:             {summary["fps"]:.2f} frames per second end to end '
          f'(latency p50 {summary["latency_ms_p50"]} ms)')
    print(f'outputs:           {out_dir}/output.mcap (open in Foxglove), keypoints.trc, '
          f'summary.json, {Path(ev["plot"]).name}, overlay.png')
    print(f'sequence + truth:  {seq_dir}')
    return 0


def default_out_dir() -> Path:
    """The project's ``bags/`` folder in a source checkout (whatever the current directory);
    ``./bags`` when the package is installed elsewhere."""
    project = Path(__file__).resolve().parents[2] / 'bags'
    return project if project.is_dir() else Path('bags')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='occ-mocap demo', description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, default=default_out_dir(),
                        help='where the sequence, bag and outputs go (default: the '
                             "project's bags/ folder, %(default)s)")
    parser.add_argument('--frames', type=int, default=50)
    parser.add_argument('--cameras', type=int, default=topics.DEFAULT_NUM_CAMERAS)
    parser.add_argument('--motion', type=Path, default=None,
                        help='BVH file (default: the embedded procedural walk)')
    parser.add_argument('--preset', choices=('clean', 'hard'), default='clean')
    parser.add_argument('--fresh', action='store_true', help='regenerate sequence and bag')
    parser.add_argument('--probe-only', action='store_true',
                        help='only replay the bag and count the images that arrive')
    args = parser.parse_args(argv)
    if args.motion is not None and not args.motion.is_file():
        print(f'occ-mocap demo: --motion {args.motion}: no such file', file=sys.stderr)
        return 2
    seq_dir, bag_dir = prepare(args.out, args.frames, args.cameras, args.motion, args.preset,
                               args.fresh)
    _run([_tool('occ-replay'), 'info', bag_dir])
    if not args.probe_only:
        try:
            return run_pipeline(bag_dir, seq_dir, args.out / 'demo_out')
        except subprocess.CalledProcessError as exc:
            print(f'occ-mocap demo: {exc.cmd[0]} failed (exit {exc.returncode})'
                  + (f': {exc.stderr.strip()}' if exc.stderr else ''), file=sys.stderr)
            return 1
    counts = probe_playback(bag_dir, args.cameras)
    from occ_tools.bagio import bag_info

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
