"""Generate a synthetic multi-camera sequence with ground truth (the engine behind ``occ-synth``).

Output layout (``OUT_DIR``; NN = 00.., NNN = 000.., frames 000000..)::

    setup/camNN.txt                                 12 numbers, row-major 3x4 world->pixel P
    rig.yaml                                        occ_msgs_py.rig file (K, R, t, size)
    sequence.yaml                                   fps, frames, cameras, size, name, preset,
                                                    effect levels, seed, motion file, placement,
                                                    chair (its boxes in world metres, or null)
    <seq>/Pictures/cam-NNN/img_NNNNNN.png           RGB images
    <seq>/SilhouettesPictures/cam-NNN/silh_NNNNNN.png  true silhouettes, mono, 255 = body
    Background/cam-NNN/img_NNNNNN.png               empty-scene frames (before the capture)
    ground_truth.trc                                15 keypoints per frame, metres
    ground_truth_body.npz                           body geometry per frame (Body.load)

The whole directory is built under a temporary name next to ``OUT_DIR`` and renamed at the end,
so an interrupted run leaves nothing that looks complete.

Placement: the motion is resampled to ``fps``, cut to the requested frames, moved so that the
horizontal centre of the pelvis trajectory's bounding box is at the origin and the lowest point
of the feet over the clip is at z = 0. A person who leaves the capture space is simply partly or
wholly out of view.

Chair (render option ``chair``, ``--set chair=true``): a chair is placed under the person from
the placed body at the clip's first frame (:func:`occ_tools.synth.chair.place_chair`; a person
who is not seated there is refused) and drawn into the capture frames but not the background
frames; ``sequence.yaml`` records its boxes under ``chair``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import re
import shutil
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from occ_msgs_py.rig import save_rig
from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.bvh import canonical_positions, read_bvh
from occ_tools.synth.body import Body
from occ_tools.synth.chair import place_chair
from occ_tools.synth.render import EFFECTS, PRESETS, Renderer, RenderOptions
from occ_tools.synth.rig import default_rig
from occ_tools.trc import write_trc

# Noisy colour images: the SUB filter with Huffman-only coding is about twice as fast as zlib's
# default and smaller; silhouettes are long runs, which RLE codes best.
PNG_PARAMS_RGB = [cv2.IMWRITE_PNG_COMPRESSION, 1,
                  cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
                  cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
PNG_PARAMS_MONO = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
                   cv2.IMWRITE_PNG_STRATEGY_RLE]
#: Background frames are captured this long before the first capture frame (s).
BACKGROUND_LEAD_S = 1.0


@dataclasses.dataclass
class SynthConfig:
    """Everything that defines a synthetic sequence (see ``occ-synth --help``)."""

    motion: Path
    cameras: int = 8
    frames: int | None = None
    width: int = 780
    height: int = 582
    fps: float = 25.0
    seed: int = 0
    scale: float = 1.0
    preset: str = 'clean'
    options: RenderOptions | None = None
    background_frames: int = 20
    start_frame: int = 0
    name: str | None = None

    def check(self) -> None:
        if self.cameras < 1:
            raise ValueError(f'--cameras must be >= 1, got {self.cameras}')
        if self.frames is not None and self.frames < 1:
            raise ValueError(f'--frames must be >= 1, got {self.frames}')
        if self.width < 16 or self.height < 16:
            raise ValueError(f'image size must be at least 16x16, got {self.width}x{self.height}')
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f'--fps must be positive, got {self.fps}')
        if self.background_frames < 0:
            raise ValueError(f'--background-frames must be >= 0, got {self.background_frames}')
        if self.start_frame < 0:
            raise ValueError(f'--start-frame must be >= 0, got {self.start_frame}')
        if self.preset not in PRESETS:
            raise ValueError(f'--preset must be one of {sorted(PRESETS)}, got "{self.preset}"')
        if self.name is not None and not re.fullmatch(r'[A-Za-z0-9_.-]+', self.name):
            raise ValueError(f'sequence name "{self.name}" must be letters, digits, _ . -')

    @property
    def render_options(self) -> RenderOptions:
        return self.options if self.options is not None else PRESETS[self.preset]

    @property
    def sequence_name(self) -> str:
        if self.name:
            return self.name
        stem = re.sub(r'[^A-Za-z0-9_.-]+', '_', Path(self.motion).stem)
        return stem or 'sequence'


def placed_body(config: SynthConfig) -> tuple[Body, np.ndarray, float]:
    """The posed, placed body of the clip, the placement offset (3,) in m and the source fps."""
    bvh = read_bvh(config.motion, scale=config.scale)
    src_fps = bvh.fps
    clip = bvh.resampled(config.fps)
    if config.start_frame >= clip.num_frames:
        raise ValueError(f'--start-frame {config.start_frame} is past the end of '
                         f'{config.motion} ({clip.num_frames} frames at {config.fps:g} fps)')
    stop = None if config.frames is None else config.start_frame + config.frames
    if stop is not None and stop > clip.num_frames:
        raise ValueError(f'{config.motion} has {clip.num_frames} frames at {config.fps:g} fps; '
                         f'--start-frame {config.start_frame} --frames {config.frames} needs '
                         f'{stop}')
    clip = clip.frames(config.start_frame, stop)
    body = Body.from_joints(canonical_positions(clip), config.fps)
    pelvis = body.keypoints[:, KEYPOINT_NAMES.index('pelvis'), :2]
    centre = 0.5 * (pelvis.min(axis=0) + pelvis.max(axis=0))
    feet = [body.capsule_names.index(n) for n in ('l_foot', 'r_foot')]
    foot_low = (np.minimum(body.capsule_a[:, feet, 2], body.capsule_b[:, feet, 2])
                - body.capsule_radius[feet]).min()
    offset = np.array([-centre[0], -centre[1], -foot_low])
    return body.translated(offset), offset, src_fps


def write_projection_txt(path: Path, camera) -> None:
    P = camera.projection_matrix
    path.write_text(' '.join(f'{x:.12g}' for x in P.reshape(-1)) + '\n')


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def generate(out_dir: os.PathLike | str, config: SynthConfig, force: bool = False,
             progress=_progress) -> Path:
    """Write a synthetic sequence to ``out_dir`` (see the module docstring).

    Raises
    ------
    FileExistsError
        ``out_dir`` exists and ``force`` is False.
    ValueError
        Bad configuration or motion file (the message names it).
    """
    out_dir = Path(out_dir)
    config.check()
    if out_dir.exists() and not force:
        raise FileExistsError(f'{out_dir} exists (use --force to replace it)')
    options = config.render_options
    body, offset, src_fps = placed_body(config)
    chair = place_chair(body, 0) if options.chair else None
    cameras = default_rig(config.cameras, config.width, config.height)
    seq = config.sequence_name
    F, B, N = body.num_frames, config.background_frames, len(cameras)
    progress(f'occ-synth: {N} cameras {config.width}x{config.height}, {F} frames at '
             f'{config.fps:g} fps + {B} background frames, preset {config.preset}, '
             f'seed {config.seed}')
    if chair is not None:
        seat = chair.box('seat').centre
        progress(f'occ-synth: chair at ({seat[0]:.2f}, {seat[1]:.2f}) m, seat top '
                 f'{chair.seat_top:.2f} m, facing ({chair.forward[0]:.2f}, '
                 f'{chair.forward[1]:.2f})')

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f'.{out_dir.name}.partial-{os.getpid()}'
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        _write_all(tmp, config, options, body, offset, src_fps, cameras, seq, progress,
                   chair)
        if out_dir.exists():
            if not force:
                raise FileExistsError(f'{out_dir} appeared while writing (use --force)')
            trash = out_dir.parent / f'.{out_dir.name}.old-{os.getpid()}'
            os.rename(out_dir, trash)
            os.rename(tmp, out_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.rename(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _write_all(root: Path, config, options, body, offset, src_fps, cameras, seq, progress,
               chair=None):
    t0 = time.monotonic()
    F, B, N = body.num_frames, config.background_frames, len(cameras)
    (root / 'setup').mkdir()
    for i, cam in enumerate(cameras):
        write_projection_txt(root / 'setup' / f'cam{i:02d}.txt', cam)
    save_rig(root / 'rig.yaml', cameras)
    pics = root / seq / 'Pictures'
    silhs = root / seq / 'SilhouettesPictures'
    bgs = root / 'Background'
    for i in range(N):
        for d in (pics, silhs) + ((bgs,) if B else ()):
            (d / f'cam-{i:03d}').mkdir(parents=True)

    renderer = Renderer(cameras, options, config.seed, chair=chair)
    progress(f'occ-synth: scene ready ({time.monotonic() - t0:.1f} s)')
    pending = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        def write(path, image):
            pending.append(pool.submit(_imwrite, path, image))
            if len(pending) > 64:
                pending.pop(0).result()

        for j in range(B):
            t = (j - B) / config.fps - BACKGROUND_LEAD_S
            for i in range(N):
                img, _ = renderer.render(i, None, 0, t, j, background=True)
                write(bgs / f'cam-{i:03d}' / f'img_{j:06d}.png', img)
        t_frames = time.monotonic()
        for f in range(F):
            shadow = renderer.shadow_map(body, f)
            for i in range(N):
                img, silh = renderer.render(i, body, f, f / config.fps, f, shadow=shadow)
                write(pics / f'cam-{i:03d}' / f'img_{f:06d}.png', img)
                write(silhs / f'cam-{i:03d}' / f'silh_{f:06d}.png', silh)
            if (f + 1) % 10 == 0 or f + 1 == F:
                rate = (f + 1) / max(time.monotonic() - t_frames, 1e-9)
                progress(f'occ-synth: frame {f + 1}/{F} ({rate:.1f} frames/s)')
        for fut in pending:
            fut.result()

    write_trc(root / 'ground_truth.trc', body.keypoints, KEYPOINT_NAMES, config.fps)
    body.save(root / 'ground_truth_body.npz')
    meta = {
        'layout': 'occ-synth',
        'name': seq,
        'fps': float(config.fps),
        'frames': int(F),
        'cameras': int(N),
        'width': int(config.width),
        'height': int(config.height),
        'background_frames': int(B),
        'preset': config.preset,
        'effects': {e: {'enabled': bool(getattr(options, e)),
                        'level': float(getattr(options, f'{e}_level'))} for e in EFFECTS},
        'render_options': options.to_dict(),
        'seed': int(config.seed),
        'motion': str(Path(config.motion).resolve()),
        'motion_scale': float(config.scale),
        'motion_fps': float(src_fps),
        'start_frame': int(config.start_frame),
        'placement_offset_m': [float(x) for x in offset],
        'chair': chair.to_dict() if chair is not None else None,
        'ground_truth': 'ground_truth.trc',
        'body': 'ground_truth_body.npz',
        'keypoints': list(KEYPOINT_NAMES),
    }
    (root / 'sequence.yaml').write_text(
        '# occ-synth sequence description (metres, seconds)\n'
        + yaml.safe_dump(meta, sort_keys=False))
    if chair is not None:
        (root / 'props.yaml').write_text(
            '# the chair as the fusion takes it (occ_fusion.props; world frame, metres):\n'
            '# fusion node props_file, occ-mocap devloop --props\n'
            + yaml.safe_dump(chair.props(), sort_keys=False))
    progress(f'occ-synth: wrote {F} x {N} images in {time.monotonic() - t0:.1f} s')


def _imwrite(path: Path, image: np.ndarray) -> None:
    params = PNG_PARAMS_RGB if image.ndim == 3 else PNG_PARAMS_MONO
    if not cv2.imwrite(str(path), image, params):
        raise OSError(f'{path}: cannot write image')
