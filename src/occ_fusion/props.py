"""Static props in the capture volume (a chair, a stool, a table): boxes the fusion knows about.

Why
---
A seated person's chair is in the scene. If the background images were taken with it in place,
its pixels look like background, and every camera that sees the chair in front of the person
carves the person away there. If they were taken of the empty room, the chair is foreground and
its visual hull merges with the person's: the tracker's blobs take it for hips and a back. A
user can say where the props stand, as boxes in the world frame (metres, z up), and the fusion
then uses them in two ways, whichever background was taken:

1. **A voxel inside a prop is not the person**: its occupancy is 0, whatever the images say.
2. **A prop hides what is behind it.** A camera whose line of sight to a voxel crosses a prop
   sees the prop there, not the voxel, whether the prop's pixel reads as background (a
   furnished background) or as foreground (an empty-room background): it carries no evidence
   about the voxel, exactly as a camera that does not see the voxel at all (eq. 1 sums the
   cameras that see it). This is the static-occluder reasoning of Guan, Franco and Pollefeys
   (3D Occlusion Inference from Silhouette Cues, CVPR 2007) with the occluder given rather than
   inferred. Beyond both papers this project follows.

What the props cannot mend: with an empty-room background a prop's pixel is foreground whether
the person is in front of the prop or not, so voxels in front of a prop keep its support (the
hull the chair and the person make together). Taking those pixels as no evidence too was
measured and dropped: it also takes away the thighs seen against the seat. Take the background
with the furniture in place.

A file (``props_file`` of the fusion node, ``--props`` of the devloop)::

    props:
      - name: seat          # optional
        centre_m: [0.10, -0.25, 0.24]
        size_m: [0.45, 0.45, 0.48]   # along the box's own x, y, z (z stays vertical)
        yaw_rad: 0.52                # rotation of the box's x axis about world z
      - name: back_rest
        centre_m: [-0.14, -0.25, 0.60]
        size_m: [0.03, 0.45, 0.56]

Measure a chair as a user would with a tape: the seat as one block from the floor to the top of
the seat (its legs and the space between them), and the back rest as a second box.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import yaml

#: Points are tested against the boxes in chunks of this many (bounds the temporaries).
_CHUNK = 1 << 17


@dataclasses.dataclass(frozen=True, eq=False)
class Props:
    """Oriented boxes (yaw about the world's z axis), world frame, metres.

    Attributes
    ----------
    names : tuple of str
    centres : ndarray, shape (n, 3)
    sizes : ndarray, shape (n, 3)
        Edge lengths along the box's own axes.
    yaws : ndarray, shape (n,)
        rad: the box's x axis is ``(cos yaw, sin yaw, 0)``.
    """

    names: tuple
    centres: np.ndarray
    sizes: np.ndarray
    yaws: np.ndarray

    def __post_init__(self):
        n = len(self.names)
        for what, a, shape in (('centres', self.centres, (n, 3)), ('sizes', self.sizes, (n, 3)),
                               ('yaws', self.yaws, (n,))):
            if np.shape(a) != shape:
                raise ValueError(f'props: {what} must have shape {shape}, got {np.shape(a)}')
            if not np.all(np.isfinite(a)):
                raise ValueError(f'props: {what} must be finite')
        if np.any(self.sizes <= 0):
            raise ValueError('props: every size must be positive (m)')

    def __len__(self) -> int:
        return len(self.names)

    @classmethod
    def from_dict(cls, data, source='props') -> Props:
        """From ``{'props': [{name?, centre_m, size_m, yaw_rad?}, ...]}`` (the file's form);
        ValueError naming ``source`` and the entry."""
        if not isinstance(data, dict) or not isinstance(data.get('props'), list):
            raise ValueError(f'{source}: expected a mapping with a list under "props"')
        names, centres, sizes, yaws = [], [], [], []
        for i, entry in enumerate(data['props']):
            where = f'{source}: props[{i}]'
            if not isinstance(entry, dict):
                raise ValueError(f'{where}: expected a mapping, got {type(entry).__name__}')
            unknown = set(entry) - {'name', 'centre_m', 'size_m', 'yaw_rad'}
            if unknown:
                raise ValueError(f'{where}: unknown keys {sorted(unknown)} (name, centre_m, '
                                 'size_m, yaw_rad)')
            for key in ('centre_m', 'size_m'):
                v = entry.get(key)
                if (not isinstance(v, (list, tuple)) or len(v) != 3
                        or not all(_is_number(x) for x in v)):
                    raise ValueError(f'{where}: {key} must be three numbers (m), got {v!r}')
            yaw = entry.get('yaw_rad', 0.0)
            if not _is_number(yaw):
                raise ValueError(f'{where}: yaw_rad must be a number (rad), got {yaw!r}')
            size = [float(x) for x in entry['size_m']]
            if min(size) <= 0:
                raise ValueError(f'{where}: size_m must be positive, got {size}')
            names.append(str(entry.get('name', f'prop{i}')))
            centres.append([float(x) for x in entry['centre_m']])
            sizes.append(size)
            yaws.append(float(yaw))
        return cls(tuple(names), np.array(centres, dtype=np.float64).reshape(-1, 3),
                   np.array(sizes, dtype=np.float64).reshape(-1, 3),
                   np.array(yaws, dtype=np.float64))

    @classmethod
    def load(cls, path: os.PathLike | str) -> Props:
        """Read a props file (module docstring); ValueError naming the file."""
        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text())
        except OSError as e:
            raise ValueError(f'props file {p}: cannot be read ({e.strerror or e})') from None
        except yaml.YAMLError as e:
            raise ValueError(f'props file {p}: not YAML ({e})') from None
        return cls.from_dict(data, f'props file {p}')

    def to_dict(self) -> dict:
        return {'props': [{'name': n, 'centre_m': [round(float(x), 6) for x in c],
                           'size_m': [round(float(x), 6) for x in s],
                           'yaw_rad': round(float(y), 6)}
                          for n, c, s, y in zip(self.names, self.centres, self.sizes, self.yaws,
                                                strict=True)]}

    def corners(self, k: int) -> np.ndarray:
        """Box ``k``'s 8 corners, shape (8, 3), world m; corner ``i`` has the signs of the bits
        of ``i`` (x: 4, y: 2, z: 1) along the box's axes."""
        signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)]) * 2.0 - 1.0
        local = signs * (0.5 * self.sizes[k])
        c, s = math.cos(self.yaws[k]), math.sin(self.yaws[k])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return self.centres[k] + local @ rot.T

    def edges(self) -> np.ndarray:
        """Every box's 12 edges as segments, shape (12 * n, 2, 3), world m (to draw them)."""
        a, b = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                         if bin(a ^ b).count('1') == 1]).T
        corners = [self.corners(k) for k in range(len(self))]
        return np.array([np.stack([c[a], c[b]], axis=1) for c in corners]).reshape(-1, 2, 3)

    def _local(self, k: int, points: np.ndarray) -> np.ndarray:
        """``points`` (n, 3) in box ``k``'s frame (its centre at 0, axes along its edges)."""
        c, s = math.cos(self.yaws[k]), math.sin(self.yaws[k])
        d = points - self.centres[k]
        out = np.empty_like(d)
        out[:, 0] = c * d[:, 0] + s * d[:, 1]
        out[:, 1] = -s * d[:, 0] + c * d[:, 1]
        out[:, 2] = d[:, 2]
        return out

    def inside(self, points) -> np.ndarray:
        """Whether each point (n, 3) lies in some box (faces included), shape (n,) bool."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(pts), dtype=bool)
        for k in range(len(self)):
            half = 0.5 * self.sizes[k]
            out |= np.all(np.abs(self._local(k, pts)) <= half, axis=1)
        return out

    def hidden(self, origin, points) -> np.ndarray:
        """Whether the segment from ``origin`` (3,) (a camera's centre) to each point (n, 3)
        crosses a box before it reaches the point, shape (n,) bool.

        A point inside a box counts as hidden when the segment enters that box before the point
        (it is inside a prop anyway). Slab test per box in the box's frame.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        out = np.zeros(len(pts), dtype=bool)
        for start in range(0, len(pts), _CHUNK):
            chunk = pts[start:start + _CHUNK]
            rel = chunk - o
            dist = np.sqrt(np.einsum('ij,ij->i', rel, rel))
            hit = out[start:start + _CHUNK]
            for k in range(len(self)):
                # only points in the cone the box's bounding sphere casts from the camera can
                # be behind it (a cheap pass over every point, the slab test on those)
                axis = self.centres[k] - o
                reach = float(np.linalg.norm(axis))
                radius = 0.5 * float(np.linalg.norm(self.sizes[k]))
                if reach <= radius:
                    cand = np.arange(len(chunk))
                else:
                    cos_cone = math.sqrt(max(0.0, 1.0 - (radius / reach) ** 2))
                    cand = np.flatnonzero((rel @ (axis / reach) >= cos_cone * dist - 1e-12)
                                          & (dist >= reach - radius))
                if cand.size:
                    hit[cand] |= self._crosses(k, o, chunk[cand])
        return out

    def _crosses(self, k: int, origin: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Slab test of box ``k`` against the segments ``origin`` -> ``points``."""
        half = 0.5 * self.sizes[k]
        lo_ = self._local(k, origin.reshape(1, 3))[0]
        d = self._local(k, points) - lo_
        with np.errstate(divide='ignore', invalid='ignore'):
            inv = 1.0 / d
            t1 = (-half - lo_) * inv
            t2 = (half - lo_) * inv
        tn = np.minimum(t1, t2)
        tf = np.maximum(t1, t2)
        # an axis the segment runs parallel to: inside the slab for all t, or never
        flat = d == 0.0
        inside_slab = np.abs(lo_) <= half
        tn = np.where(flat, np.where(inside_slab, -np.inf, np.inf), tn)
        tf = np.where(flat, np.where(inside_slab, np.inf, -np.inf), tf)
        t_enter = tn.max(axis=1)
        t_exit = tf.min(axis=1)
        # the segment is t in [0, 1]; the point itself (t = 1) does not hide itself
        return (t_enter <= t_exit) & (t_exit >= 0.0) & (t_enter < 1.0 - 1e-9)

    def hidden_from(self, cameras, points) -> np.ndarray:
        """:meth:`hidden` from every camera's centre, shape (len(cameras), n) bool."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.stack([self.hidden(c.center_in_world, pts) for c in cameras]).reshape(
            len(cameras), len(pts))

    def check_cameras(self, cameras) -> None:
        """ValueError when a camera's centre (:class:`~occ_msgs_py.camera.CameraModel`) is
        inside a prop: the rig or the props file is wrong."""
        inside = self.inside(np.array([c.center_in_world for c in cameras]).reshape(-1, 3))
        if np.any(inside):
            bad = [c.name or f'camera {k}' for k, (c, i) in enumerate(zip(cameras, inside,
                                                                           strict=True)) if i]
            raise ValueError(f'props: camera(s) {", ".join(bad)} inside a prop box; the props '
                             'file is in another frame or unit than the rig?')


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
