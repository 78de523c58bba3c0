"""``occ-synth``: synthetic multi-camera sequences with ground truth, from a BVH motion."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from occ_tools.synth.generate import SynthConfig, generate
from occ_tools.synth.render import PRESETS, RenderOptions


def _parse_override(text: str, options: RenderOptions) -> RenderOptions:
    if '=' not in text:
        raise ValueError(f'--set expects NAME=VALUE, got "{text}"')
    key, value = (s.strip() for s in text.split('=', 1))
    fields = {f.name: f for f in dataclasses.fields(RenderOptions)}
    if key not in fields:
        raise ValueError(f'--set: unknown option "{key}" (known: {", ".join(fields)})')
    current = getattr(options, key)
    if isinstance(current, bool):
        if value.lower() not in ('true', 'false', '1', '0', 'on', 'off'):
            raise ValueError(f'--set {key}: expected true/false, got "{value}"')
        parsed = value.lower() in ('true', '1', 'on')
    else:
        try:
            parsed = float(value)
        except ValueError:
            raise ValueError(f'--set {key}: expected a number, got "{value}"') from None
    return dataclasses.replace(options, **{key: parsed})


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='occ-synth',
        description='Render a synthetic multi-camera sequence (4D Repository layout) of a '
                    'volumetric body driven by a BVH motion, with ground truth: '
                    'ground_truth.trc (15 keypoints, m) and ground_truth_body.npz.')
    p.add_argument('out_dir', type=Path, help='output directory (written atomically)')
    p.add_argument('--motion', type=Path, required=True, help='BVH motion file')
    p.add_argument('--cameras', type=int, default=8, help='number of ring cameras (8)')
    p.add_argument('--frames', type=int, default=None,
                   help='frames to render (default: the whole clip)')
    p.add_argument('--width', type=int, default=780)
    p.add_argument('--height', type=int, default=582)
    p.add_argument('--fps', type=float, default=25.0, help='output frame rate (Hz)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--scale', type=float, default=1.0, help='metres per BVH unit (1)')
    p.add_argument('--preset', choices=sorted(PRESETS), default='clean',
                   help='clean: mild noise only; hard: every effect at realistic strength')
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='override one render option of the preset, e.g. shadow=true, '
                        'noise_level=3, chair=true (a chair under a seated person, in the '
                        'capture frames only) (repeatable)')
    p.add_argument('--background-frames', type=int, default=20)
    p.add_argument('--start-frame', type=int, default=0,
                   help='first frame of the clip, at the output frame rate')
    p.add_argument('--name', default=None, help='sequence name (default: the motion file stem)')
    p.add_argument('--force', action='store_true', help='replace an existing OUT_DIR')
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        options = PRESETS[args.preset]
        for text in args.set:
            options = _parse_override(text, options)
        config = SynthConfig(
            motion=args.motion, cameras=args.cameras, frames=args.frames, width=args.width,
            height=args.height, fps=args.fps, seed=args.seed, scale=args.scale,
            preset=args.preset, options=options, background_frames=args.background_frames,
            start_frame=args.start_frame, name=args.name)
        out = generate(args.out_dir, config, force=args.force)
    except (ValueError, FileExistsError) as exc:
        print(f'occ-synth: error: {exc}', file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
