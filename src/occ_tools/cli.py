"""``occ-mocap``: the umbrella command for offline work.

Every subcommand is a ``main(argv)`` of an :mod:`occ_tools` module; ``occ-mocap COMMAND
--help`` lists its options.
"""

from __future__ import annotations

import argparse
import sys

from occ_msgs_py import __version__
from occ_tools import consistency, demo, devloop, evaluate, overlay, prop_background, smooth, warmup
from occ_tools.bench import fusion as bench_fusion
from occ_tools.bench import ik as bench_ik
from occ_tools.pipeline import run

# name -> (function taking argv, one-line help)
SUBCOMMANDS = {
    'demo': (demo.main, 'synthesise, convert, replay and track the default sequence'),
    'bench-fusion': (bench_fusion.main, 'occupancy-grid fusion speed and 3D IoU'),
    'bench-ik': (bench_ik.main, 'CCD inverse kinematics success rate and speed'),
    'run': (run.run_main, 'run fusion + tracker on a bag, write outputs'),
    'eval': (evaluate.eval_main, 'compare tracker output with ground truth'),
    'devloop': (devloop.main, 'fusion + tracker without ROS on a sequence, error and timing'),
    'overlay': (overlay.main, 'draw the tracked skeleton over the camera images (PNG, MP4)'),
    'consistency': (consistency.main, "share of the skeleton inside every camera's foreground"),
    'prop-background': (prop_background.main,
                        "learn the props into each camera's background from a tracked run"),
    'smooth': (smooth.main, "zero-lag smoothed copies of a finished run's motion files (TRC, "
                            'CSV, C3D, BVH)'),
    'warm-up': (warmup.main, 'compile every numba kernel into the cache (make install runs it)'),
}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(
        prog='occ-mocap',
        description='Markerless motion capture in 3D probabilistic occupancy grids: offline tools.',
        epilog='Run "occ-mocap COMMAND --help" for the options of a command.')
    parser.add_argument('--version', action='version', version=f'occ-mocap {__version__}')
    parser.add_argument('command', choices=sorted(SUBCOMMANDS), metavar='COMMAND',
                        help='; '.join(f'{k}: {v[1]}' for k, v in SUBCOMMANDS.items()))
    parser.add_argument('args', nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    if not argv:
        parser.print_help()
        return 2
    ns = parser.parse_args(argv[:1]) if argv[0] not in ('-h', '--help', '--version') \
        else parser.parse_args(argv)
    return int(SUBCOMMANDS[ns.command][0](argv[1:]) or 0)


if __name__ == '__main__':
    sys.exit(main())
