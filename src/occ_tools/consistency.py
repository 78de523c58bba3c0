"""``occ-mocap consistency OUT BAG [--json] [--stride N] [--background-frames N] [--props FILE]``:
does the tracked skeleton lie on the person in every camera?

Real recordings come without ground truth. What can be checked is that the skeleton is where the
cameras see something: every bone (:data:`occ_tools.runio.BONES`, 14 between the 15 keypoints)
is sampled at ``--samples`` points (ends included), each sample is projected into every camera
(with its lens distortion), and a sample that falls inside the image counts as *inside* when the
camera's foreground holds its pixel. ``inside_fraction`` is the share of inside samples among
those in the images, overall and per camera and per bone; 1 means that no part of the skeleton
sticks out of any silhouette.

Foreground: the bag's ``/camN/silhouette`` images when it has them, else each image against the
background model of the fusion node (:class:`occ_fusion.background.BackgroundModel` learned from
the first ``--background-frames`` of the bag's background frames, default 20 as the node): a
pixel is foreground when the uniform colour density of eq. 7 beats the background's Gaussian of
eq. 8 (equal priors; :func:`foreground_mask`).

What it does not say: a skeleton can be inside every silhouette and still be wrong (a leg
folded into the chair, both arms in the trunk); and whatever else the cameras see as foreground
(a chair that is not in the background) counts as inside. It is a necessary condition of a good
track, the one a real recording allows.

``--props FILE`` (the fusion's props file, :mod:`occ_fusion.props`) adds the other side: a
skeleton has no business inside the chair. ``in_props_fraction`` is the share of the bone samples
of the posed frames that lie inside a prop box (3D), overall and per bone (``bones_in_props``):
a leg folded into the chair's seat shows there, whatever the silhouettes say.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from occ_fusion.background import LOG_UNIFORM_YUV, BackgroundModel, rgb_to_yuv
from occ_fusion.props import Props
from occ_tools.runio import BONES, BagFrames, bone_samples, run_keypoints

DEFAULT_SAMPLES = 11
DEFAULT_BACKGROUND_FRAMES = 20


def foreground_mask(model: BackgroundModel, rgb) -> np.ndarray:
    """Pixels where the foreground's uniform density (eq. 7) beats the background's (eq. 8).

    .. math:: F(p) = [\\log \\mathcal{N}(I_p; \\mu_p, \\Sigma_p) < \\log U]

    Returns a (H, W) bool array.
    """
    return model.log_density(rgb_to_yuv(rgb)) < LOG_UNIFORM_YUV


def sample_hits(cameras, masks, keypoints, per_bone: int = DEFAULT_SAMPLES):
    """Per camera, ``(in_image, inside)`` bool arrays of shape (len(BONES), per_bone)."""
    pts = bone_samples(keypoints, per_bone)
    out = []
    for cam, mask in zip(cameras, masks, strict=True):
        px, _ = cam.project(pts)
        in_image = cam.in_image(px)
        inside = np.zeros(in_image.shape, dtype=bool)
        if in_image.any():
            uv = np.rint(px[in_image]).astype(np.int64)
            inside[in_image] = mask[uv[:, 1], uv[:, 0]]
        out.append((in_image, inside))
    return out


def consistency(out_dir, bag_dir, stride: int = 1, per_bone: int = DEFAULT_SAMPLES,
                background_frames: int = DEFAULT_BACKGROUND_FRAMES, props_path=None) -> dict:
    """The measurement of the module docstring; a JSON-ready dict."""
    if stride < 1 or per_bone < 2 or background_frames < 1:
        raise ValueError('--stride and --background-frames must be >= 1, --samples >= 2')
    props = Props.load(props_path) if props_path is not None else None
    keypoints = run_keypoints(out_dir)
    bag = BagFrames(bag_dir)
    stamps = bag.stamps[::stride]
    posed = [s for s in stamps if s in keypoints]
    if bag.has_silhouettes:
        source = 'silhouettes (/camN/silhouette of the bag)'
        models = None
    elif bag.has_backgrounds:
        bgs = bag.backgrounds(background_frames)
        models = [BackgroundModel.from_frames(f) for f in bgs]
        source = (f'background model from {min(len(f) for f in bgs)} background frames per '
                  'camera, eq. 7 against eq. 8')
    else:
        raise ValueError(f'{bag_dir}: neither silhouettes nor background frames: no foreground')
    n_cam = len(bag.cameras)
    in_img = np.zeros((n_cam, len(BONES)), dtype=np.int64)
    inside = np.zeros_like(in_img)
    for _stamp, images in bag.frames(posed, silhouettes=models is None):
        masks = images if models is None else [foreground_mask(m, img)
                                               for m, img in zip(models, images, strict=True)]
        for c, (ii, ins) in enumerate(sample_hits(bag.cameras, masks, keypoints[_stamp],
                                                  per_bone)):
            in_img[c] += ii.sum(axis=1)
            inside[c] += ins.sum(axis=1)

    def frac(a, b):
        return round(float(a) / float(b), 4) if b else None

    extra = {}
    if props is not None:
        in_props = np.zeros(len(BONES), dtype=np.int64)
        for stamp in posed:
            samples = bone_samples(keypoints[stamp], per_bone)
            in_props += props.inside(samples.reshape(-1, 3)).reshape(len(BONES), -1).sum(axis=1)
        total = len(posed) * per_bone
        extra = {'in_props_fraction': frac(in_props.sum(), total * len(BONES)),
                 'bones_in_props': {name: frac(in_props[b], total)
                                    for b, (name, _i, _j) in enumerate(BONES)},
                 'props': str(props_path)}
    return {
        'inside_fraction': frac(inside.sum(), in_img.sum()),
        'cameras': {cam.name: {'inside_fraction': frac(inside[c].sum(), in_img[c].sum()),
                               'samples_in_image': int(in_img[c].sum())}
                    for c, cam in enumerate(bag.cameras)},
        'bones': {name: frac(inside[:, b].sum(), in_img[:, b].sum())
                  for b, (name, _i, _j) in enumerate(BONES)},
        'frames': len(stamps), 'frames_with_pose': len(posed),
        'frames_without_pose': len(stamps) - len(posed), 'stride': stride,
        'samples_per_bone': per_bone, 'foreground': source, **extra,
    }


def format_report(r: dict) -> str:
    lines = [f'inside_fraction: {r["inside_fraction"]} over {r["frames_with_pose"]} frames with '
             f'a pose ({r["frames_without_pose"]} of {r["frames"]} without)',
             f'foreground: {r["foreground"]}', 'per camera:']
    lines += [f'  {n}: {c["inside_fraction"]} ({c["samples_in_image"]} samples in the image)'
              for n, c in r['cameras'].items()]
    worst = sorted(((v, k) for k, v in r['bones'].items() if v is not None))[:4]
    lines.append('least inside bones: ' + ', '.join(f'{k} {v}' for v, k in worst))
    if 'in_props_fraction' in r:
        most = sorted(((v, k) for k, v in r['bones_in_props'].items() if v), reverse=True)[:4]
        lines.append(f'in_props_fraction: {r["in_props_fraction"]} of the bone samples inside '
                     f'the props ({r["props"]})'
                     + (': ' + ', '.join(f'{k} {v}' for v, k in most) if most else ''))
    return '\n'.join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='occ-mocap consistency',
                                description=__doc__.split('\n\n')[1].replace('\n', ' '))
    p.add_argument('out_dir', type=Path, help='an occ-mocap run output (keypoints.csv)')
    p.add_argument('bag_dir', type=Path, help='the bag the run was made from')
    p.add_argument('--json', action='store_true', help='print JSON')
    p.add_argument('--stride', type=int, default=1, metavar='N', help='every Nth frame')
    p.add_argument('--samples', type=int, default=DEFAULT_SAMPLES, metavar='N',
                   help=f'samples per bone, ends included (default {DEFAULT_SAMPLES})')
    p.add_argument('--background-frames', type=int, default=DEFAULT_BACKGROUND_FRAMES,
                   metavar='N', help='background frames the model learns from (default 20)')
    p.add_argument('--props', type=Path, default=None, metavar='FILE',
                   help='also the share of the skeleton inside these props (in_props_fraction)')
    args = p.parse_args(argv)
    try:
        r = consistency(args.out_dir, args.bag_dir, stride=args.stride, per_bone=args.samples,
                        background_frames=args.background_frames, props_path=args.props)
    except (ValueError, FileNotFoundError) as exc:
        print(f'occ-mocap consistency: {exc}', file=sys.stderr)
        return 2
    print(json.dumps(r, indent=2) if args.json else format_report(r))
    return 0


if __name__ == '__main__':
    sys.exit(main())
