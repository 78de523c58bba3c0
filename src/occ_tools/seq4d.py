"""Multi-camera image sequences on disk: the INRIA 4D Repository layout and its relatives.

:func:`open_sequence` recognises three layouts:

``occ-synth`` (written by ``occ-synth``)
    ``rig.yaml``, ``sequence.yaml`` (fps, name, ...), ``setup/camNN.txt``,
    ``<seq>/Pictures/cam-NNN/img_NNNNNN.png``,
    ``<seq>/SilhouettesPictures/cam-NNN/silh_NNNNNN.png``, ``Background/cam-NNN/img_NNNNNN.png``,
    ``ground_truth.trc``, ``ground_truth_body.npz``.
    Cameras come from the rig file.
``4drepository`` (the INRIA 4D Repository)
    ``setup/camNN.txt`` (a 3x4 world-to-pixel matrix), ``<seq>/Pictures/cam-NNN/img_NNNNNN.png``,
    optional ``<seq>/SilhouettesPictures/cam-NNN/silh_NNNNNN.png`` and ``<seq>/Models/Off/``.
    No rig file: each camera's image size is read from its first image. Camera ``NN`` of
    ``setup`` pairs with ``cam-0NN`` of ``Pictures`` by number.
``flat`` (GrImage course samples, as in shared/data/grimage-dancer)
    ``camNN_<take>_<frame>.png``, ``silh_camNN_<take>_<frame>.pbm``, ``camNN.xml``. One take.

Frames are addressed by their position ``i`` in :attr:`Sequence.frame_numbers` (0-based), not by
the number in the file name. Cameras are named ``cam0``..``camN`` in index order. A sequence
without silhouettes has ``silhouette_paths = None`` and :meth:`Sequence.read_silhouette` returns
None; one without background frames has ``num_background_frames == 0`` and
:meth:`Sequence.read_background` raises ``IndexError``. A bad or inconsistent sequence (a camera
missing a frame, differing image sizes, bad calibration) raises ``ValueError`` naming the file.
"""

from __future__ import annotations

import dataclasses
import os
import re
import struct
from pathlib import Path

import cv2
import numpy as np

from occ_msgs_py.camera import CameraModel, read_grimage_xml, read_projection_txt
from occ_msgs_py.fileio import read_yaml
from occ_msgs_py.rig import load_rig
from occ_msgs_py.topics import camera_name

LAYOUTS = ('occ-synth', '4drepository', 'flat')


@dataclasses.dataclass
class Sequence:
    """A calibrated multi-camera sequence (see the module docstring).

    Attributes
    ----------
    root : Path
    layout : str
        One of :data:`LAYOUTS`.
    name : str
    cameras : list of CameraModel
        Named ``cam0``.. in index order.
    frame_numbers : list of int
        Frame numbers from the file names, ascending.
    fps : float or None
        None when the layout does not say.
    image_paths : list of list of Path
        ``image_paths[cam][i]``.
    silhouette_paths : list of list of Path, or None
    background_paths : list of list of Path
        ``background_paths[cam][j]`` (empty lists when there are none).
    ground_truth_path, body_path, rig_path, models_dir : Path or None
    """

    root: Path
    layout: str
    name: str
    cameras: list
    frame_numbers: list
    fps: float | None
    image_paths: list
    silhouette_paths: list | None
    background_paths: list
    ground_truth_path: Path | None = None
    body_path: Path | None = None
    rig_path: Path | None = None
    models_dir: Path | None = None

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    @property
    def num_frames(self) -> int:
        return len(self.frame_numbers)

    @property
    def num_background_frames(self) -> int:
        return min((len(p) for p in self.background_paths), default=0)

    @property
    def has_silhouettes(self) -> bool:
        return self.silhouette_paths is not None

    def _check(self, cam_index: int, i: int, count: int, what: str) -> None:
        if not 0 <= cam_index < self.num_cameras:
            raise IndexError(f'{self.root}: camera {cam_index} out of range '
                             f'0..{self.num_cameras - 1}')
        if not 0 <= i < count:
            raise IndexError(f'{self.root}: {what} {i} out of range 0..{count - 1}')

    def image_path(self, cam_index: int, i: int) -> Path:
        self._check(cam_index, i, self.num_frames, 'frame')
        return self.image_paths[cam_index][i]

    def silhouette_path(self, cam_index: int, i: int) -> Path | None:
        self._check(cam_index, i, self.num_frames, 'frame')
        return None if self.silhouette_paths is None else self.silhouette_paths[cam_index][i]

    def background_path(self, cam_index: int, j: int) -> Path:
        self._check(cam_index, j, self.num_background_frames, 'background frame')
        return self.background_paths[cam_index][j]

    def _read_rgb(self, path: Path, cam_index: int) -> np.ndarray:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f'{path}: cannot read image')
        _check_size(path, img.shape[:2], self.cameras[cam_index])
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def read_image(self, cam_index: int, i: int) -> np.ndarray:
        """Image of frame ``i`` from camera ``cam_index``, shape (H, W, 3), uint8 RGB."""
        return self._read_rgb(self.image_path(cam_index, i), cam_index)

    def read_silhouette(self, cam_index: int, i: int) -> np.ndarray | None:
        """Silhouette, shape (H, W), uint8 in {0, 255} (255 = foreground); None if none."""
        path = self.silhouette_path(cam_index, i)
        if path is None:
            return None
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f'{path}: cannot read silhouette')
        _check_size(path, img.shape[:2], self.cameras[cam_index])
        return np.where(img > 127, 255, 0).astype(np.uint8)

    def read_background(self, cam_index: int, j: int) -> np.ndarray:
        """Empty-scene frame ``j`` of camera ``cam_index``, shape (H, W, 3), uint8 RGB."""
        return self._read_rgb(self.background_path(cam_index, j), cam_index)


# -- helpers --------------------------------------------------------------------------------------
def _check_size(path, shape, camera: CameraModel) -> None:
    if tuple(shape) != camera.image_shape:
        raise ValueError(f'{path}: image is {shape[1]}x{shape[0]}, camera {camera.name} is '
                         f'{camera.width}x{camera.height}')


def image_size(path: os.PathLike | str) -> tuple[int, int]:
    """``(width, height)`` of an image, from the header for PNG and PNM files."""
    path = Path(path)
    try:
        with open(path, 'rb') as fh:
            head = fh.read(64)
    except OSError as exc:
        raise ValueError(f'{path}: cannot read ({exc.strerror})') from None
    if head[:8] == b'\x89PNG\r\n\x1a\n' and head[12:16] == b'IHDR':
        w, h = struct.unpack('>II', head[16:24])
        return int(w), int(h)
    if head[:1] == b'P' and head[1:2] in b'123456':
        text = re.sub(rb'#[^\n]*\n', b' ', head[2:])
        fields = text.split()
        if len(fields) >= 2:
            try:
                return int(fields[0]), int(fields[1])
            except ValueError:
                pass
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f'{path}: cannot read image')
    return img.shape[1], img.shape[0]


def _numbered(directory: Path, pattern: str) -> dict[int, Path]:
    rx = re.compile(pattern)
    out = {}
    for p in directory.iterdir():
        m = rx.fullmatch(p.name)
        if m:
            n = int(m.group(1))
            if n in out:
                raise ValueError(f'{p}: frame {n} appears twice in {directory}')
            out[n] = p
    return out


def _camera_dirs(directory: Path) -> dict[int, Path]:
    return {int(m.group(1)): p for p in directory.iterdir()
            if p.is_dir() and (m := re.fullmatch(r'cam-(\d+)', p.name))}


def _frames_per_camera(dirs: list[Path], pattern: str, what: str, frames=None):
    """Paths ``[cam][i]`` for ascending frame numbers; all cameras must have the same frames."""
    per_cam = [_numbered(d, pattern) for d in dirs]
    if frames is None:
        frames = sorted(per_cam[0]) if per_cam else []
        if not frames:
            raise ValueError(f'{dirs[0]}: no {what} files')
    want = set(frames)
    for d, found in zip(dirs, per_cam, strict=True):
        missing = sorted(want - set(found))
        extra = sorted(set(found) - want)
        if missing:
            example = pattern.replace(r'(\d+)', f'{missing[0]:06d}').replace('\\', '')
            raise ValueError(f'{d / example}: missing ({what} for frame {missing[0]}; '
                             f'{len(missing)} missing in {d})')
        if extra:
            raise ValueError(f'{found[extra[0]]}: {what} for frame {extra[0]}, which other '
                             'cameras lack')
    return frames, [[found[n] for n in frames] for found in per_cam]


def _check_first_images(cameras, image_paths, silhouette_paths) -> None:
    for k, cam in enumerate(cameras):
        _check_size(image_paths[k][0], image_size(image_paths[k][0])[::-1], cam)
        if silhouette_paths is not None:
            p = silhouette_paths[k][0]
            _check_size(p, image_size(p)[::-1], cam)


def _background(root: Path, n: int) -> list[list[Path]]:
    bg = root / 'Background'
    if not bg.is_dir():
        return [[] for _ in range(n)]
    dirs = _camera_dirs(bg)
    if sorted(dirs) != list(range(n)):
        raise ValueError(f'{bg}: expected camera folders cam-000..cam-{n - 1:03d}, found '
                         f'{", ".join(d.name for _, d in sorted(dirs.items())) or "none"}')
    cam_dirs = [dirs[k] for k in range(n)]
    if not any(_numbered(d, r'img_(\d+)\.png') for d in cam_dirs):
        return [[] for _ in range(n)]
    _, paths = _frames_per_camera(cam_dirs, r'img_(\d+)\.png', 'background image')
    return paths


def _optional(path: Path) -> Path | None:
    return path if path.is_file() else None


# -- layouts --------------------------------------------------------------------------------------
def _open_repository(root: Path, seq: str | None, synth_meta: dict | None) -> Sequence:
    setup = root / 'setup'
    txts = {int(m.group(1)): p for p in setup.iterdir()
            if (m := re.fullmatch(r'cam(\d+)\.txt', p.name))}
    if not txts:
        raise ValueError(f'{setup}: no camNN.txt calibration files')
    if seq is None:
        if synth_meta is not None and 'name' in synth_meta:
            seq = str(synth_meta['name'])
        else:
            candidates = sorted(p.name for p in root.iterdir() if (p / 'Pictures').is_dir())
            if len(candidates) != 1:
                raise ValueError(f'{root}: expected one sequence folder holding Pictures/, '
                                 f'found {candidates or "none"} (pass seq=)')
            seq = candidates[0]
    pictures = root / seq / 'Pictures'
    if not pictures.is_dir():
        raise ValueError(f'{pictures}: no such folder')
    cam_dirs = _camera_dirs(pictures)
    if sorted(cam_dirs) != sorted(txts):
        raise ValueError(f'{pictures}: camera folders {sorted(cam_dirs)} do not match the '
                         f'calibration files {sorted(txts)} in {setup}')
    order = sorted(txts)
    frames, images = _frames_per_camera([cam_dirs[k] for k in order], r'img_(\d+)\.png',
                                        'image')
    silh_root = root / seq / 'SilhouettesPictures'
    silhouettes = None
    if silh_root.is_dir():
        silh_dirs = _camera_dirs(silh_root)
        missing = [k for k in order if k not in silh_dirs]
        if missing:
            raise ValueError(f'{silh_root / f"cam-{missing[0]:03d}"}: missing silhouette folder')
        _, silhouettes = _frames_per_camera([silh_dirs[k] for k in order], r'silh_(\d+)\.png',
                                            'silhouette', frames)
    rig_path = None
    if synth_meta is not None:
        rig_path = root / 'rig.yaml'
        cameras = [dataclasses.replace(c, name=camera_name(i))
                   for i, c in enumerate(load_rig(rig_path))]
        if len(cameras) != len(order):
            raise ValueError(f'{rig_path}: {len(cameras)} cameras but {len(order)} in {setup}')
        # rig.yaml (with distortion) is what is used; setup/camNN.txt must say the same, else
        # one of the two is wrong and a user must know which one a tool reads
        for k, n in enumerate(order):
            cam = cameras[k]
            try:
                txt = read_projection_txt(txts[n], cam.width, cam.height, name=cam.name)
            except ValueError as exc:
                reason = str(exc).removeprefix(f'{txts[n]}: ')
                raise ValueError(f'{txts[n]}: {reason} (the sequence is calibrated by '
                                 f'{rig_path}; fix or remove the .txt)') from None
            P, Q = cam.projection_matrix, txt.projection_matrix
            if not np.allclose(P / np.linalg.norm(P), Q / np.linalg.norm(Q), atol=1e-4):
                raise ValueError(f'{txts[n]}: its projection matrix is not camera {cam.name} of '
                                 f'{rig_path}; fix or remove the .txt')
    else:
        sizes = [image_size(images[k][0]) for k in range(len(order))]
        for k in range(1, len(order)):
            if sizes[k] != sizes[0]:
                raise ValueError(f'{images[k][0]}: image is {sizes[k][0]}x{sizes[k][1]}, '
                                 f'{images[0][0]} is {sizes[0][0]}x{sizes[0][1]}')
        cameras = [read_projection_txt(txts[n], sizes[k][0], sizes[k][1], name=camera_name(k))
                   for k, n in enumerate(order)]
    _check_first_images(cameras, images, silhouettes)
    fps = None
    if synth_meta is not None and synth_meta.get('fps') is not None:
        fps = float(synth_meta['fps'])
    models = root / seq / 'Models' / 'Off'
    return Sequence(
        root=root, layout='occ-synth' if synth_meta is not None else '4drepository', name=seq,
        cameras=cameras, frame_numbers=frames, fps=fps, image_paths=images,
        silhouette_paths=silhouettes, background_paths=_background(root, len(order)),
        ground_truth_path=_optional(root / 'ground_truth.trc'),
        body_path=_optional(root / 'ground_truth_body.npz'), rig_path=rig_path,
        models_dir=models if models.is_dir() else None)


def _open_flat(root: Path) -> Sequence:
    rx = re.compile(r'cam(\d+)_(\d+)_(\d+)\.png')
    found: dict[int, dict[int, Path]] = {}
    takes = set()
    for p in root.iterdir():
        m = rx.fullmatch(p.name)
        if m:
            cam, take, frame = int(m.group(1)), m.group(2), int(m.group(3))
            takes.add(take)
            found.setdefault(cam, {})[frame] = p
    if not found:
        raise ValueError(f'{root}: no camNN_<take>_<frame>.png images')
    if len(takes) != 1:
        raise ValueError(f'{root}: images of several takes {sorted(takes)}; one is supported')
    take = takes.pop()
    order = sorted(found)
    frames = sorted(found[order[0]])
    images, silhouettes, cameras = [], [], []
    have_silh = any(root.glob('silh_cam*.pbm'))
    for n in order:
        missing = sorted(set(frames) - set(found[n]))
        extra = sorted(set(found[n]) - set(frames))
        if missing or extra:
            f = (missing or extra)[0]
            raise ValueError(f'{root / f"cam{n:02d}_{take}_{f:010d}.png"}: camera {n} '
                             f'{"lacks" if missing else "has an extra"} frame {f}')
    for k, n in enumerate(order):
        images.append([found[n][f] for f in frames])
        if have_silh:
            paths = []
            for img in images[-1]:
                sp = root / ('silh_' + img.stem + '.pbm')
                if not sp.is_file():
                    raise ValueError(f'{sp}: missing silhouette')
                paths.append(sp)
            silhouettes.append(paths)
        xml = root / f'cam{n:02d}.xml'
        if not xml.is_file():
            raise ValueError(f'{xml}: missing calibration')
        w, h = image_size(images[-1][0])
        if cameras and (w, h) != (cameras[0].width, cameras[0].height):
            raise ValueError(f'{images[-1][0]}: image is {w}x{h}, camera 0 is '
                             f'{cameras[0].width}x{cameras[0].height}')
        cameras.append(read_grimage_xml(xml, w, h, name=camera_name(k)))
    sil = silhouettes if have_silh else None
    _check_first_images(cameras, images, sil)
    return Sequence(root=root, layout='flat', name=take, cameras=cameras, frame_numbers=frames,
                    fps=None, image_paths=images, silhouette_paths=sil,
                    background_paths=[[] for _ in cameras])


def open_sequence(path: os.PathLike | str, seq: str | None = None) -> Sequence:
    """Open a sequence in any of :data:`LAYOUTS` (detected from the files present).

    Parameters
    ----------
    path : path-like
        The sequence root (holding ``setup/``, or the flat files).
    seq : str, optional
        Sequence folder for a 4D Repository root holding several.

    Raises
    ------
    ValueError
        Unknown layout or a bad/inconsistent sequence; the message names the file.
    """
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f'{root}: not a directory')
    meta_path = root / 'sequence.yaml'
    if meta_path.is_file() and (root / 'rig.yaml').is_file():
        meta = read_yaml(meta_path, 'sequence file')
        if not isinstance(meta, dict):
            raise ValueError(f'{meta_path}: expected a mapping')
        return _open_repository(root, seq, meta)
    if (root / 'setup').is_dir():
        return _open_repository(root, seq, None)
    if any(root.glob('cam*.xml')):
        return _open_flat(root)
    raise ValueError(f'{root}: not a sequence (no setup/, no rig.yaml + sequence.yaml, no '
                     'camNN.xml)')
