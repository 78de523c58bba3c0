"""``occ-mocap``: the umbrella command for offline work.

Each subcommand lives with the package it measures or runs and is imported only when called, so
``occ-mocap --help`` stays fast and a missing optional piece does not break the others.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from occ_msgs_py import __version__

# name -> (module:function taking argv, one-line help)
SUBCOMMANDS = {
    'demo': ('occ_msgs_py.demo:main', 'synthesise, convert, replay and track the default sequence'),
    'bench-fusion': ('occ_fusion.bench:main', 'occupancy-grid fusion speed and 3D IoU'),
    'bench-ik': ('skeleton_ik.bench:main', 'CCD inverse kinematics success rate and speed'),
    'run': ('blob_tracker.offline:run_main', 'run fusion + tracker on a bag, write outputs'),
    'eval': ('blob_tracker.offline:eval_main', 'compare tracker output with ground truth'),
}


def _load(target: str):
    module, func = target.split(':')
    return getattr(importlib.import_module(module), func)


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
    target = SUBCOMMANDS[ns.command][0]
    try:
        func = _load(target)
    except (ImportError, AttributeError) as exc:
        print(f'occ-mocap {ns.command}: not available in this installation ({exc})',
              file=sys.stderr)
        return 2
    return int(func(argv[1:]) or 0)


if __name__ == '__main__':
    sys.exit(main())
