"""Multi-camera video recordings: one video file per camera, synchronised by frame index.

A recording is given either as a directory in the layout of ``../shared/data/uu-seated``::

    ROOT/camN/video.<ext>        the capture (any container OpenCV reads: avi, mp4, mkv, ...)
    ROOT/camN/background.<ext>   optional: the empty scene
    ROOT/camN/config.xml         the calibration (any format of occ_tools.rigimport), unless a
                                 rig file is given

(cameras ordered by the number in ``camN`` and named ``cam0``.. in that order, as the bag's
topics), or by explicit options: one video per rig camera (:func:`open_videos`).

Synchronisation: sync frame ``i`` is frame ``i + offset[c]`` of camera ``c``'s video (offsets
default to 0 and may be negative). The frames kept are ``range(start, stop, stride)`` of the sync
index; by default every frame that all cameras have. Videos whose lengths differ once the
offsets are applied are refused unless a frame range is given, since frame-index
synchronisation is then in doubt (a dropped frame breaks it).

Backgrounds, in order of preference: a background video per camera (``background_count`` frames
spread evenly over it); a range of capture frames given as empty (``background_frames``,
sync indices, the same count spread over it); or, when there is neither, an estimate: the
per-pixel temporal median of ``background_count`` capture frames spread over the kept range,
written as a single background frame, with a warning (whatever did not move, such as a seated
person or a chair, becomes background).

Frame counts are counted by decoding (``CAP_PROP_FRAME_COUNT`` is an estimate from the
container: 134 for the 132 frames of ``uu-seated/cam1/background.avi``). Every error names the
file: cannot open, frame size not the rig's, too few frames for the range.
"""

from __future__ import annotations

import dataclasses
import queue
import re
import threading
from pathlib import Path

import cv2
import numpy as np

from occ_msgs_py.camera import CameraModel
from occ_msgs_py.rig import load_rig
from occ_msgs_py.topics import camera_name
from occ_tools.rigimport import VIDEO_SUFFIXES, read_calibrations, to_project_frame

DEFAULT_BACKGROUND_COUNT = 20
CALIBRATION_NAMES = ('config.xml', 'calibration.xml', 'config.yaml', 'config.yml')


@dataclasses.dataclass(frozen=True)
class FrameRange:
    """A half-open range of sync frame indices, ``start:stop`` (``stop`` None: to the end)."""

    start: int = 0
    stop: int | None = None

    @classmethod
    def parse(cls, text: str, what: str = '--frames') -> FrameRange:
        m = re.fullmatch(r'\s*(-?\d*)\s*:\s*(-?\d*)\s*', str(text))
        if not m:
            raise ValueError(f'{what} must be START:END (frame indices, END excluded, either may '
                             f'be left out), got {text!r}')
        start = int(m.group(1)) if m.group(1) else 0
        stop = int(m.group(2)) if m.group(2) else None
        if start < 0 or (stop is not None and stop <= start):
            raise ValueError(f'{what} {text!r}: need 0 <= START < END')
        return cls(start, stop)


def count_frames(path) -> int:
    """Number of frames a video decodes to; ValueError naming the file if it cannot be read."""
    cap = _open(path)
    n = 0
    try:
        while cap.grab():
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise ValueError(f'{path}: no frame could be decoded')
    return n


def _open(path) -> cv2.VideoCapture:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f'{path}: no such video file')
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise ValueError(f'{path}: cannot open as a video (OpenCV reads avi, mp4, mkv, ...)')
    return cap


def video_size(path) -> tuple[int, int]:
    cap = _open(path)
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        cap.release()


def video_fps(path) -> float | None:
    cap = _open(path)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    return fps if np.isfinite(fps) and 0 < fps < 1000 else None


def read_frames(path, indices, camera: CameraModel | None = None):
    """Yield the RGB frames ``indices`` (ascending, >= 0) of a video, decoding sequentially.

    Raises ValueError naming the file when it ends before the last index or a frame has another
    size than ``camera``'s.
    """
    indices = list(indices)
    if any(b <= a for a, b in zip(indices, indices[1:], strict=False)) or (indices and
                                                                          indices[0] < 0):
        raise ValueError(f'{path}: frame indices must be ascending and >= 0')
    if not indices:
        return
    cap = _open(path)
    try:
        pos = 0
        for want in indices:
            while pos < want:
                if not cap.grab():
                    raise ValueError(f'{path}: ends after {pos} frames, frame {indices[-1]} '
                                     'is needed')
                pos += 1
            ok, bgr = cap.read()
            if not ok:
                raise ValueError(f'{path}: ends after {pos} frames, frame {indices[-1]} '
                                 'is needed')
            pos += 1
            if camera is not None and bgr.shape[:2] != camera.image_shape:
                raise ValueError(f'{path}: frames are {bgr.shape[1]}x{bgr.shape[0]}, camera '
                                 f'{camera.name} of the rig is {camera.width}x{camera.height}')
            yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    finally:
        cap.release()


def evenly(lo: int, hi: int, count: int) -> list[int]:
    """``count`` distinct indices spread evenly over ``range(lo, hi)`` (all if fewer)."""
    n = hi - lo
    if n <= count:
        return list(range(lo, hi))
    return sorted({lo + int(round(k * (n - 1) / (count - 1))) for k in range(count)}) \
        if count > 1 else [lo + n // 2]


def _threaded(gen, ahead: int = 2):
    """Run a generator in a thread, ``ahead`` items in advance (cv2 decodes without the GIL)."""
    q: queue.Queue = queue.Queue(maxsize=ahead)
    done = object()
    stop = threading.Event()

    def work():
        try:
            for item in gen:
                while not stop.is_set():
                    try:
                        q.put(('item', item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(('end', done))
        except BaseException as exc:  # handed to the consumer
            q.put(('error', exc))

    t = threading.Thread(target=work, daemon=True)
    t.start()
    try:
        while True:
            kind, item = q.get()
            if kind == 'end':
                return
            if kind == 'error':
                raise item
            yield item
    finally:
        stop.set()
        t.join(timeout=5)


@dataclasses.dataclass
class VideoSequence:
    """A synchronised video recording ready to convert (see the module docstring).

    Attributes
    ----------
    root : Path or None
    name : str
    cameras : list of CameraModel
        Named ``cam0``.. in order; image sizes are the videos'.
    videos : list of Path
    frame_counts : list of int
        Decoded frames per video.
    offsets : list of int
    sync_indices : list of int
        The kept sync frames.
    background_videos : list of Path or None
    background_range : FrameRange or None
    background_count : int
    fps : float or None
    notes : list of str
        What was decided (printed by ``occ-replay convert``); warnings start with ``warning:``.
    """

    root: Path | None
    name: str
    cameras: list
    videos: list
    frame_counts: list
    offsets: list
    sync_indices: list
    background_videos: list | None
    background_range: FrameRange | None
    background_count: int
    fps: float | None
    notes: list
    has_silhouettes: bool = False

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    @property
    def num_frames(self) -> int:
        return len(self.sync_indices)

    @property
    def background_mode(self) -> str:
        if self.background_videos is not None:
            return 'video'
        return 'range' if self.background_range is not None else 'estimated'

    @property
    def num_background_frames(self) -> int:
        if self.background_mode == 'estimated':
            return 1
        if self.background_mode == 'range':
            r = self.background_range
            return len(evenly(r.start, r.stop, self.background_count))
        return min(len(evenly(0, n, self.background_count)) for n in self._bg_counts)

    def __post_init__(self):
        self._bg_counts = ([count_frames(p) for p in self.background_videos]
                           if self.background_videos is not None else [])

    def _sync_frames(self, sync_indices):
        """Yield one list of RGB images (one per camera) per sync index."""
        readers = [read_frames(v, [i + o for i in sync_indices], cam)
                   for v, o, cam in zip(self.videos, self.offsets, self.cameras, strict=True)]
        yield from (list(images) for images in zip(*readers, strict=True))

    def iter_backgrounds(self):
        """Yield the background frame sets (lists of (H, W, 3) uint8 RGB, one per camera)."""
        mode = self.background_mode
        if mode == 'video':
            n = self.num_background_frames
            readers = [read_frames(p, evenly(0, c, n), cam) for p, c, cam in
                       zip(self.background_videos, self._bg_counts, self.cameras, strict=True)]
            yield from _threaded(list(s) for s in zip(*readers, strict=True))
        elif mode == 'range':
            r = self.background_range
            yield from _threaded(self._sync_frames(evenly(r.start, r.stop,
                                                          self.background_count)))
        else:
            yield self.estimate_background()

    def estimate_background(self) -> list[np.ndarray]:
        """Per camera, the per-pixel median of ``background_count`` capture frames spread over
        the kept range, (H, W, 3) uint8 RGB."""
        idx = [self.sync_indices[k] for k in evenly(0, len(self.sync_indices),
                                                    self.background_count)]
        stacks = [[] for _ in self.cameras]
        for images in self._sync_frames(idx):
            for c, img in enumerate(images):
                stacks[c].append(img)
        return [np.median(np.stack(s), axis=0).round().astype(np.uint8) for s in stacks]

    def iter_frames(self):
        """Yield ``(images, None)`` per kept frame (no silhouettes in videos)."""
        yield from ((images, None) for images in _threaded(self._sync_frames(self.sync_indices)))


def _parse_offsets(offsets: dict | None, names: list[str]) -> list[int]:
    offsets = dict(offsets or {})
    unknown = sorted(set(offsets) - set(names))
    if unknown:
        raise ValueError(f'--offset {unknown[0]}: no such camera (cameras: {", ".join(names)})')
    out = []
    for n in names:
        try:
            out.append(int(offsets.get(n, 0)))
        except (TypeError, ValueError):
            raise ValueError(f'--offset {n}={offsets[n]!r}: not an integer') from None
    return out


def build_sequence(cameras, videos, backgrounds=None, offsets=None, frames: FrameRange | None =
                   None, stride: int = 1, background_frames: FrameRange | None = None,
                   background_count: int = DEFAULT_BACKGROUND_COUNT, root=None, name='video',
                   notes=None) -> VideoSequence:
    """Check a recording against its rig and settle the frames to convert.

    Parameters
    ----------
    cameras : list of CameraModel
        In bag order; named ``cam0``...
    videos : list of path
        One per camera.
    backgrounds : list of path, optional
        Background videos, one per camera.
    offsets : dict, optional
        ``{camera name: frame offset}``.
    frames : FrameRange, optional
    stride : int
    background_frames : FrameRange, optional
        Capture frames (sync indices) of the empty scene.
    background_count : int
        Background frames written per camera (and frames of the median estimate).
    """
    notes = list(notes or [])
    names = [c.name for c in cameras]
    if len(videos) != len(cameras):
        raise ValueError(f'{len(videos)} videos for {len(cameras)} cameras')
    if stride < 1:
        raise ValueError(f'--stride must be >= 1, got {stride}')
    if background_count < 1:
        raise ValueError(f'--background-count must be >= 1, got {background_count}')
    if backgrounds is not None and background_frames is not None:
        raise ValueError('give background videos or --background-frames, not both')
    videos = [Path(v) for v in videos]
    off = _parse_offsets(offsets, names)
    for v, cam in zip(videos, cameras, strict=True):
        w, h = video_size(v)
        if (w, h) != (cam.width, cam.height):
            raise ValueError(f'{v}: frames are {w}x{h}, camera {cam.name} of the rig is '
                             f'{cam.width}x{cam.height}')
    counts = [count_frames(v) for v in videos]
    lo = max([0] + [-o for o in off])
    ends = [n - o for n, o in zip(counts, off, strict=True)]
    hi = min(ends)
    if hi <= lo:
        raise ValueError(f'{videos[0]}: the videos share no frame with these offsets '
                         f'({", ".join(f"{n}={o}" for n, o in zip(names, off, strict=True))})')
    if frames is None and len(set(ends)) > 1:
        k = int(np.argmax(ends))
        j = int(np.argmin(ends))
        raise ValueError(
            f'{videos[k]}: {counts[k]} frames, but {videos[j]} has {counts[j]} (offsets '
            f'{off[k]} and {off[j]}): frame counts differ beyond the offsets, so the cameras may '
            'not be synchronised by frame index; give --offset CAM=N, or --frames START:END to '
            'convert the part they share')
    if frames is not None:
        stop = hi if frames.stop is None else frames.stop
        for v, n, o in zip(videos, counts, off, strict=True):
            if frames.start + o < 0:
                raise ValueError(f'{v}: --frames starts at {frames.start}, before the first '
                                 f'frame of this camera (offset {o})')
            if stop + o > n:
                raise ValueError(f'{v}: {n} frames, fewer than --frames {frames.start}:{stop} '
                                 f'asks (offset {o}: frames up to {stop + o - 1})')
        start = frames.start
    else:
        start, stop = lo, hi
    sync = list(range(start, stop, stride))
    notes.append(f'frames: {len(sync)} ({start}:{stop}, stride {stride}) of {len(videos)} '
                 f'videos with {", ".join(str(n) for n in counts)} frames, offsets '
                 f'{", ".join(str(o) for o in off)}')
    if background_frames is not None:
        bstop = hi if background_frames.stop is None else background_frames.stop
        for v, n, o in zip(videos, counts, off, strict=True):
            if background_frames.start + o < 0 or bstop + o > n:
                raise ValueError(f'{v}: {n} frames, --background-frames '
                                 f'{background_frames.start}:{bstop} lies outside (offset {o})')
        background_frames = FrameRange(background_frames.start, bstop)
        notes.append(f'background: {len(evenly(background_frames.start, bstop, background_count))}'
                     f' frames spread over capture frames {background_frames.start}:{bstop} '
                     '(given as empty)')
    if backgrounds is not None:
        backgrounds = [Path(b) for b in backgrounds]
        if len(backgrounds) != len(cameras):
            raise ValueError(f'{len(backgrounds)} background videos for {len(cameras)} cameras')
        for b, cam in zip(backgrounds, cameras, strict=True):
            w, h = video_size(b)
            if (w, h) != (cam.width, cam.height):
                raise ValueError(f'{b}: frames are {w}x{h}, camera {cam.name} of the rig is '
                                 f'{cam.width}x{cam.height}')
    fps = video_fps(videos[0])
    seq = VideoSequence(root=Path(root) if root else None, name=name, cameras=list(cameras),
                        videos=videos, frame_counts=counts, offsets=off, sync_indices=sync,
                        background_videos=backgrounds, background_range=background_frames,
                        background_count=background_count,
                        fps=fps / stride if fps else None, notes=notes)
    if backgrounds is not None:
        seq.notes.append(f'background: {seq.num_background_frames} frames per camera spread over '
                         f'the background videos ({", ".join(map(str, seq._bg_counts))} frames)')
    if seq.background_mode == 'estimated':
        seq.notes.append(
            f"warning: no background video and no --background-frames: each camera's "
            f'background is ESTIMATED as the per-pixel median of '
            f'{min(background_count, len(sync))} capture frames spread over the recording; '
            'whatever stays still in them (a seated person, a chair) becomes background and '
            'is lost from the occupancy grid. Record the empty scene (--background-video) or '
            'name empty frames (--background-frames)')
    return seq


def is_video_dir(root) -> bool:
    """Whether ``root`` holds ``camN/video.<ext>`` folders (the uu-seated layout)."""
    root = Path(root)
    return root.is_dir() and bool(_camera_dirs(root))


def _camera_dirs(root: Path) -> dict[int, Path]:
    out = {}
    for p in root.iterdir():
        m = re.fullmatch(r'cam[-_]?(\d+)', p.name)
        if p.is_dir() and m and _find(p, 'video'):
            out[int(m.group(1))] = p
    return out


def _find(folder: Path, stem: str) -> Path | None:
    hits = sorted(p for p in folder.iterdir()
                  if p.stem == stem and p.suffix.lower() in VIDEO_SUFFIXES)
    return hits[0] if hits else None


def open_video_dir(root, rig=None, **options) -> VideoSequence:
    """A recording in the uu-seated layout (module docstring); ``options`` as
    :func:`build_sequence`. ``rig`` (a rig file) replaces the per-camera calibrations."""
    root = Path(root)
    dirs = _camera_dirs(root)
    if not dirs:
        raise ValueError(f'{root}: no camN/video.<ext> folders')
    order = [dirs[k] for k in sorted(dirs)]
    videos = [_find(d, 'video') for d in order]
    bgs = [_find(d, 'background') for d in order]
    notes = [f'layout: {len(order)} camera folders in {root} '
             f'({", ".join(f"{camera_name(k)} <- {d.name}" for k, d in enumerate(order))})']
    if rig is not None:
        cameras = load_rig(rig)
        if len(cameras) != len(order):
            raise ValueError(f'{rig}: {len(cameras)} cameras, but {root} has {len(order)} '
                             'camera folders')
        notes.append(f'calibration: {rig}')
    else:
        calibs = []
        for d in order:
            found = [d / n for n in CALIBRATION_NAMES if (d / n).is_file()]
            if not found:
                raise ValueError(f'{d}: no calibration ({" or ".join(CALIBRATION_NAMES)}); give '
                                 '--rig RIG.yaml (occ-replay rig-import makes one)')
            calibs.append(found[0])
        sizes = [video_size(v) for v in videos]
        srcs = read_calibrations(calibs)
        for s, size in zip(srcs, sizes, strict=True):
            if s.size is None:
                s.size = size
        result = to_project_frame(srcs)
        cameras = result.cameras
        notes += [f'calibration: {n}' for n in result.notes]
    present = [b is not None for b in bgs]
    if any(present) and not all(present):
        missing = order[present.index(False)]
        raise ValueError(f'{missing}: no background video, while other cameras have one')
    backgrounds = bgs if all(present) else None
    if backgrounds is not None and options.get('background_frames') is not None:
        notes.append('background: --background-frames given, the background videos are not '
                     'used')
        backgrounds = None
    return build_sequence(cameras, videos, backgrounds=backgrounds, root=root, name=root.name,
                          notes=notes, **options)


def open_videos(videos: dict, rig, backgrounds: dict | None = None, **options) -> VideoSequence:
    """A recording given by options: ``videos`` maps every camera name of the rig file to its
    video (``backgrounds`` likewise to background videos)."""
    cameras = load_rig(rig)
    names = [c.name for c in cameras]
    for what, given in (('--video', videos), ('--background-video', backgrounds)):
        if given is None:
            continue
        unknown = sorted(set(given) - set(names))
        if unknown:
            raise ValueError(f'{what} {unknown[0]}=...: {rig} has no camera {unknown[0]!r} '
                             f'(cameras: {", ".join(names)})')
        missing = [n for n in names if n not in given]
        if missing:
            raise ValueError(f'{what}: no file for camera {missing[0]} of {rig} (give one '
                             f'{what} NAME=PATH per camera: {", ".join(names)})')
    offsets = dict(options.pop('offsets', None) or {})
    unknown = sorted(set(offsets) - set(names))
    if unknown:
        raise ValueError(f'--offset {unknown[0]}=...: {rig} has no camera {unknown[0]!r} '
                         f'(cameras: {", ".join(names)})')
    renamed = [dataclasses.replace(c, name=camera_name(k)) for k, c in enumerate(cameras)]
    notes = [f'calibration: {rig}']
    if names != [c.name for c in renamed]:
        notes.append('cameras renamed in rig order for the bag topics: ' + ', '.join(
            f'{n} -> {r.name}' for n, r in zip(names, renamed, strict=True)))
    return build_sequence(
        renamed, [videos[n] for n in names],
        backgrounds=None if backgrounds is None else [backgrounds[n] for n in names],
        offsets={camera_name(names.index(k)): v for k, v in offsets.items()},
        notes=notes, name=Path(videos[names[0]]).parent.name, **options)
