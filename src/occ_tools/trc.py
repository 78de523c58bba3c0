"""OpenSim TRC marker files (tab-separated text), written and read.

Layout::

    PathFileType  4  (X/Y/Z)  ground_truth.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  ...
    25        25          100        15          m      25            1                   ...
    Frame#  Time  pelvis        neck          ...
                  X1  Y1  Z1    X2  Y2  Z2    ...
    <blank line>
    1       0.000000  ...

``Frame#`` counts from 1 (OpenSim's habit); ``Time`` is in seconds. A missing marker in a frame is
written ``NaN`` in each of its three fields: OpenSim's ``TRCFileAdapter`` splits a row on tabs
and refuses one with fewer fields than ``2 + 3 x NumMarkers`` ("Unexpected number of columns"),
which a row ending in empty fields becomes, and reads ``NaN`` as a missing marker. Reading takes
``NaN`` and empty fields (files of earlier versions) alike.

:func:`zup_to_yup` turns positions of the project's z-up world into OpenSim's y-up axes the way
Pose2Sim does (``trc_Zup_to_Yup``: X <- y, Y <- z, Z <- x, a rotation).

Both the tracker's output and the synthetic ground truth use this format with the markers in
:data:`occ_msgs_py.topics.KEYPOINT_NAMES` order, in metres, world frame (z up unless written
with ``occ-mocap run --trc-axes yup``).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from occ_msgs_py.fileio import write_text_atomic

_UNIT_TO_METRES = {'m': 1.0, 'cm': 0.01, 'mm': 0.001}


@dataclasses.dataclass
class TrcData:
    """Contents of a TRC file.

    Attributes
    ----------
    marker_names : list of str
    positions : ndarray, shape (num_frames, num_markers, 3)
        In ``units``; NaN where a marker is missing.
    times : ndarray, shape (num_frames,)
        Seconds.
    frame_numbers : ndarray of int, shape (num_frames,)
    data_rate : float
        Hz.
    units : str
    """

    marker_names: list
    positions: np.ndarray
    times: np.ndarray
    frame_numbers: np.ndarray
    data_rate: float
    units: str = 'm'

    def in_metres(self) -> np.ndarray:
        """Positions converted to metres, shape (num_frames, num_markers, 3)."""
        if self.units not in _UNIT_TO_METRES:
            raise ValueError(f'unknown TRC units "{self.units}" (know {sorted(_UNIT_TO_METRES)})')
        return self.positions * _UNIT_TO_METRES[self.units]


#: Axis conventions :func:`write_trc` callers choose between (``occ-mocap run --trc-axes``).
TRC_AXES = ('zup', 'yup')


def zup_to_yup(positions) -> np.ndarray:
    """Positions ``(..., 3)`` of a z-up frame in y-up axes: ``(X, Y, Z) = (y, z, x)``.

    The cyclic permutation is a proper rotation (det +1) and is Pose2Sim's Z-up to Y-up
    conversion; :func:`yup_to_zup` undoes it.
    """
    p = np.asarray(positions, dtype=np.float64)
    return p[..., [1, 2, 0]]


def yup_to_zup(positions) -> np.ndarray:
    """The inverse of :func:`zup_to_yup`: ``(x, y, z) = (Z, X, Y)``."""
    p = np.asarray(positions, dtype=np.float64)
    return p[..., [2, 0, 1]]


def _fmt(x: float) -> str:
    return 'NaN' if not np.isfinite(x) else f'{x:.6f}'


def write_trc(path: os.PathLike | str, positions, marker_names, data_rate: float,
              times=None, units: str = 'm') -> None:
    """Write a TRC file (atomically: temporary name, then rename).

    Parameters
    ----------
    path : path-like
    positions : array-like, shape (num_frames, num_markers, 3)
        Marker positions in ``units``; NaN marks a missing marker (written ``NaN``).
    marker_names : sequence of str
        No tabs, no empty names.
    data_rate : float
        Frames per second (Hz).
    times : array-like, shape (num_frames,), optional
        Seconds; default ``frame_index / data_rate``.
    units : str
        ``'m'`` (default), ``'cm'`` or ``'mm'``.
    """
    path = Path(path)
    pos = np.asarray(positions, dtype=np.float64)
    names = [str(n) for n in marker_names]
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise ValueError(f'positions must have shape (frames, markers, 3), got {pos.shape}')
    if pos.shape[1] != len(names):
        raise ValueError(f'{len(names)} marker names for {pos.shape[1]} markers')
    for n in names:
        if not n or any(c in n for c in '\t\r\n'):
            raise ValueError(f'marker name {n!r} is empty or holds a tab/newline')
    if len(set(names)) != len(names):
        raise ValueError('marker names repeat')
    if not np.isfinite(data_rate) or data_rate <= 0:
        raise ValueError(f'data_rate must be positive, got {data_rate}')
    if units not in _UNIT_TO_METRES:
        raise ValueError(f'units must be one of {sorted(_UNIT_TO_METRES)}, got "{units}"')
    F, M, _ = pos.shape
    t = np.arange(F) / data_rate if times is None else np.asarray(times, dtype=np.float64)
    if t.shape != (F,):
        raise ValueError(f'times must have shape ({F},), got {t.shape}')
    lines = [
        f'PathFileType\t4\t(X/Y/Z)\t{path.name}',
        'DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t'
        'OrigDataStartFrame\tOrigNumFrames',
        f'{data_rate:.6g}\t{data_rate:.6g}\t{F}\t{M}\t{units}\t{data_rate:.6g}\t1\t{F}',
        'Frame#\tTime\t' + '\t\t\t'.join(names),
        '\t\t' + '\t'.join(f'X{k + 1}\tY{k + 1}\tZ{k + 1}' for k in range(M)),
        '',
    ]
    for f in range(F):
        values = '\t'.join(_fmt(x) for x in pos[f].reshape(-1))
        lines.append(f'{f + 1}\t{t[f]:.6f}\t{values}')
    write_text_atomic(path, '\n'.join(lines) + '\n')


def read_trc(path: os.PathLike | str) -> TrcData:
    """Read a TRC file; ``ValueError`` names the file and line of anything malformed."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f'{path}: cannot read ({exc})') from None
    if len(lines) < 5 or not lines[0].startswith('PathFileType'):
        raise ValueError(f'{path}:1: not a TRC file (no PathFileType header)')
    keys = lines[1].split('\t')
    vals = lines[2].split('\t')
    if len(vals) < len(keys):
        raise ValueError(f'{path}:3: {len(keys)} header keys but {len(vals)} values')
    header = dict(zip([k.strip() for k in keys], [v.strip() for v in vals], strict=False))
    for key in ('DataRate', 'NumFrames', 'NumMarkers', 'Units'):
        if key not in header:
            raise ValueError(f'{path}:2: header lacks {key}')
    try:
        data_rate = float(header['DataRate'])
        num_frames = int(header['NumFrames'])
        num_markers = int(header['NumMarkers'])
    except ValueError:
        raise ValueError(f'{path}:3: bad DataRate/NumFrames/NumMarkers') from None
    name_fields = lines[3].split('\t')
    if name_fields[:2] != ['Frame#', 'Time']:
        raise ValueError(f'{path}:4: expected "Frame#<tab>Time" before the marker names')
    names = [n.strip() for n in name_fields[2:] if n.strip()]
    if len(names) != num_markers:
        raise ValueError(f'{path}:4: header says {num_markers} markers, found {len(names)} names')
    rows = [(k + 1, ln) for k, ln in enumerate(lines[5:], start=5) if ln.strip()]
    if len(rows) != num_frames:
        raise ValueError(f'{path}: header says {num_frames} frames, file has {len(rows)} rows')
    pos = np.full((num_frames, num_markers, 3), np.nan)
    times = np.empty(num_frames)
    frames = np.empty(num_frames, dtype=np.int64)
    ncol = 2 + 3 * num_markers
    for f, (lineno, ln) in enumerate(rows):
        fields = ln.rstrip('\r\n').split('\t')
        if len(fields) > ncol and all(not x.strip() for x in fields[ncol:]):
            fields = fields[:ncol]
        if len(fields) < 2 or len(fields) > ncol:
            raise ValueError(f'{path}:{lineno}: expected up to {ncol} fields, got {len(fields)}')
        fields += [''] * (ncol - len(fields))
        try:
            frames[f] = int(fields[0])
            times[f] = float(fields[1])
            pos[f] = np.array([float(x) if x.strip() else np.nan for x in fields[2:]]
                              ).reshape(num_markers, 3)
        except ValueError:
            raise ValueError(f'{path}:{lineno}: a field is not a number') from None
    return TrcData(marker_names=names, positions=pos, times=times, frame_numbers=frames,
                   data_rate=data_rate, units=header['Units'])
