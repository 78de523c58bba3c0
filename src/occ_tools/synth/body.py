"""The volumetric ground-truth body: capsules and ellipsoids posed from BVH joint positions.

This body is deliberately *not* the tracker's 21-joint skeleton: it is a set of solids with human
proportions (pelvis, torso and head are ellipsoids; neck, clavicles, arms, hands, thighs, shins and
feet are capsules) placed on the joints of a motion-capture file. It is what the renderer draws,
so the true occupied volume of a synthetic sequence is exactly :meth:`Body.contains`.

Geometry (world frame, metres)
------------------------------
- A capsule is the set of points within ``radius`` of the segment ``a``-``b``.
- An ellipsoid has a ``center``, a rotation whose columns are its axes in the world
  (``axes[:, k]``), and semi-axis lengths ``radii``; inside means
  ``|| diag(1/radii) axes^T (p - center) || <= 1``.

Ground-truth keypoints (:data:`occ_msgs_py.topics.KEYPOINT_NAMES`)
---------------------------------------------------------------
Taken from the BVH joints: pelvis = the root (``Hips``), neck = the joint between the lower and
upper neck (CMU ``Neck1`` / ``Neck``), head = the centre of the head ellipsoid (between the skull
base and the crown, where a head marker cluster's centre is), shoulders = the upper-arm joints,
elbows, wrists, hips = the thigh joints, knees, ankles. Every keypoint lies inside the body.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from occ_msgs_py.topics import KEYPOINT_NAMES

#: Capsules: (name, from-joint, to-joint, radius at body scale 1, m).
CAPSULES = (
    ('neck', 'neck_base', 'head', 0.055),
    ('l_clavicle', 'neck_base', 'l_shoulder', 0.050),
    ('r_clavicle', 'neck_base', 'r_shoulder', 0.050),
    ('l_upper_arm', 'l_shoulder', 'l_elbow', 0.050),
    ('r_upper_arm', 'r_shoulder', 'r_elbow', 0.050),
    ('l_forearm', 'l_elbow', 'l_wrist', 0.040),
    ('r_forearm', 'r_elbow', 'r_wrist', 0.040),
    ('l_hand', 'l_wrist', 'l_hand_tip', 0.035),
    ('r_hand', 'r_wrist', 'r_hand_tip', 0.035),
    ('l_thigh', 'l_hip', 'l_knee', 0.075),
    ('r_thigh', 'r_hip', 'r_knee', 0.075),
    ('l_shin', 'l_knee', 'l_ankle', 0.055),
    ('r_shin', 'r_knee', 'r_ankle', 0.055),
    ('l_foot', 'l_heel', 'l_toe_tip', 0.035),
    ('r_foot', 'r_heel', 'r_toe_tip', 0.035),
)
#: Ellipsoids: (name, semi-axes (lateral, front-back, along the segment) at body scale 1, m).
ELLIPSOIDS = (
    ('pelvis', (0.165, 0.110, 0.120)),
    ('torso', (0.160, 0.105, 0.0)),      # the last semi-axis follows the spine length
    ('head', (0.075, 0.095, 0.115)),
)
PART_NAMES = tuple(c[0] for c in CAPSULES) + tuple(e[0] for e in ELLIPSOIDS)

#: Leg length (hip to ankle) of the reference body whose radii are listed above, m.
REFERENCE_LEG_LENGTH = 0.80
#: Distance from the skull base (the Head joint) to the head ellipsoid's centre, body scale 1, m.
HEAD_CENTER_OFFSET = 0.09
#: The heel (the foot capsule's back end) lies this far below the ankle along the shin, body
#: scale 1, m.
HEEL_DROP = 0.04


def _unit(v, fallback):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    fb = np.broadcast_to(np.asarray(fallback, dtype=np.float64), v.shape)
    return np.where(n > 1e-9, v / np.maximum(n, 1e-12), fb)


def _frame(axis_z, lateral):
    """Rotation matrices (F, 3, 3) with columns (x, y, z): z along ``axis_z``, x ~ ``lateral``."""
    z = _unit(axis_z, (0.0, 0.0, 1.0))
    x = lateral - np.sum(lateral * z, axis=-1, keepdims=True) * z
    x = _unit(x, (1.0, 0.0, 0.0))
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


@dataclasses.dataclass
class Body:
    """The posed body over a clip.

    Attributes
    ----------
    capsule_a, capsule_b : ndarray, shape (F, Nc, 3)
        Capsule segment end points per frame (m).
    capsule_radius : ndarray, shape (Nc,)
    ellipsoid_center : ndarray, shape (F, Ne, 3)
    ellipsoid_axes : ndarray, shape (F, Ne, 3, 3)
        Columns are the ellipsoid's axes in the world.
    ellipsoid_radii : ndarray, shape (Ne, 3)
    keypoints : ndarray, shape (F, 15, 3)
        Ground-truth keypoints in :data:`KEYPOINT_NAMES` order (m).
    fps : float
    """

    capsule_a: np.ndarray
    capsule_b: np.ndarray
    capsule_radius: np.ndarray
    ellipsoid_center: np.ndarray
    ellipsoid_axes: np.ndarray
    ellipsoid_radii: np.ndarray
    keypoints: np.ndarray
    fps: float
    capsule_names: tuple = tuple(c[0] for c in CAPSULES)
    ellipsoid_names: tuple = tuple(e[0] for e in ELLIPSOIDS)

    @property
    def num_frames(self) -> int:
        return int(self.capsule_a.shape[0])

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_joints(cls, joints: dict, fps: float, body_scale: float | None = None) -> Body:
        """Pose the body on canonical joint positions.

        Parameters
        ----------
        joints : dict
            Canonical joint name (:data:`occ_tools.bvh.CANONICAL_JOINTS`) to positions,
            shape (F, 3), world frame, metres.
        fps : float
            Frame rate of the clip (Hz).
        body_scale : float, optional
            Multiplies every radius; by default the mean leg length over
            :data:`REFERENCE_LEG_LENGTH`.
        """
        J = {k: np.asarray(v, dtype=np.float64) for k, v in joints.items()}
        if body_scale is None:
            leg = np.mean([np.linalg.norm(J[f'{s}_knee'] - J[f'{s}_hip'], axis=-1).mean()
                           + np.linalg.norm(J[f'{s}_ankle'] - J[f'{s}_knee'], axis=-1).mean()
                           for s in 'lr'])
            body_scale = float(np.clip(leg / REFERENCE_LEG_LENGTH, 0.6, 1.5))
        s = body_scale
        for side in 'lr':
            shin = _unit(J[f'{side}_ankle'] - J[f'{side}_knee'], (0.0, 0.0, -1.0))
            J[f'{side}_heel'] = J[f'{side}_ankle'] + HEEL_DROP * s * shin
        caps_a = np.stack([J[a] for _, a, _, _ in CAPSULES], axis=1)
        caps_b = np.stack([J[b] for _, _, b, _ in CAPSULES], axis=1)
        caps_r = np.array([r for *_, r in CAPSULES]) * s

        lateral_hips = J['l_hip'] - J['r_hip']
        lateral_shoulders = J['l_shoulder'] - J['r_shoulder']
        # Pelvis: between the root and the thigh joints, upright along the lower spine.
        hip_mid = 0.5 * (J['l_hip'] + J['r_hip'])
        pelvis_c = 0.5 * (J['hips'] + hip_mid)
        pelvis_R = _frame(J['spine'] - hip_mid, lateral_hips)
        # Torso: from the root to the neck joint.
        torso_c = 0.5 * (J['hips'] + J['neck'])
        torso_half = 0.5 * np.linalg.norm(J['neck'] - J['hips'], axis=-1).mean() + 0.04 * s
        torso_R = _frame(J['neck'] - J['hips'], lateral_shoulders)
        # Head: along the skull base -> crown direction.
        head_R = _frame(J['head_top'] - J['head'], lateral_shoulders)
        head_c = J['head'] + HEAD_CENTER_OFFSET * s * head_R[..., 2]
        ell_c = np.stack([pelvis_c, torso_c, head_c], axis=1)
        ell_R = np.stack([pelvis_R, torso_R, head_R], axis=1)
        radii = []
        for name, r in ELLIPSOIDS:
            r = np.array(r, dtype=np.float64) * s
            if name == 'torso':
                r[2] = torso_half
            radii.append(r)
        ell_r = np.array(radii)

        kp_source = {
            'pelvis': J['hips'], 'neck': J['neck'], 'head': head_c,
            'l_shoulder': J['l_shoulder'], 'l_elbow': J['l_elbow'], 'l_wrist': J['l_wrist'],
            'r_shoulder': J['r_shoulder'], 'r_elbow': J['r_elbow'], 'r_wrist': J['r_wrist'],
            'l_hip': J['l_hip'], 'l_knee': J['l_knee'], 'l_ankle': J['l_ankle'],
            'r_hip': J['r_hip'], 'r_knee': J['r_knee'], 'r_ankle': J['r_ankle'],
        }
        keypoints = np.stack([kp_source[k] for k in KEYPOINT_NAMES], axis=1)
        return cls(capsule_a=caps_a, capsule_b=caps_b, capsule_radius=caps_r,
                   ellipsoid_center=ell_c, ellipsoid_axes=ell_R, ellipsoid_radii=ell_r,
                   keypoints=keypoints, fps=float(fps))

    def translated(self, offset) -> Body:
        """The same body moved by ``offset`` (3,) metres."""
        o = np.asarray(offset, dtype=np.float64)
        return dataclasses.replace(
            self, capsule_a=self.capsule_a + o, capsule_b=self.capsule_b + o,
            ellipsoid_center=self.ellipsoid_center + o, keypoints=self.keypoints + o)

    def lowest_point(self) -> np.ndarray:
        """Lowest surface height of the body in each frame, shape (F,), metres."""
        caps = np.minimum(self.capsule_a[..., 2], self.capsule_b[..., 2]) - self.capsule_radius
        # Lowest z of an ellipsoid: centre z - sqrt(sum_k (radii_k * axes[2, k])^2).
        ext = np.sqrt(np.sum((self.ellipsoid_axes[:, :, 2, :] * self.ellipsoid_radii) ** 2, -1))
        ells = self.ellipsoid_center[..., 2] - ext
        return np.minimum(caps.min(axis=1), ells.min(axis=1))

    def bounds(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi), each (3,), of the body in ``frame`` (m)."""
        f = self._check_frame(frame)
        r = self.capsule_radius[:, None]
        lo = np.minimum(self.capsule_a[f], self.capsule_b[f]) - r
        hi = np.maximum(self.capsule_a[f], self.capsule_b[f]) + r
        ext = np.sqrt(np.sum((self.ellipsoid_axes[f] * self.ellipsoid_radii[:, None, :]) ** 2,
                             axis=-1))
        lo = np.vstack([lo, self.ellipsoid_center[f] - ext]).min(axis=0)
        hi = np.vstack([hi, self.ellipsoid_center[f] + ext]).max(axis=0)
        return lo, hi

    def height(self, frame: int) -> float:
        """Top of the body minus its lowest point in ``frame`` (m)."""
        lo, hi = self.bounds(frame)
        return float(hi[2] - lo[2])

    # -- the ground-truth volume ----------------------------------------------------------------
    def _check_frame(self, frame) -> int:
        f = int(frame)
        if f < 0 or f >= self.num_frames:
            raise ValueError(f'frame {frame} out of range 0..{self.num_frames - 1}')
        return f

    def part_distance(self, points_in_world, frame: int) -> np.ndarray:
        """Signed inside-ness per part, shape (N, num_parts): <= 0 inside the part.

        Capsules give the true signed distance (m); ellipsoids ``||q|| - 1`` in the normalised
        ellipsoid coordinates (unitless), which has the same sign.
        """
        f = self._check_frame(frame)
        p = np.asarray(points_in_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f'points_in_world must have shape (N, 3), got {p.shape}')
        a, b = self.capsule_a[f], self.capsule_b[f]
        ab = b - a
        ab2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-18)
        ap = p[:, None, :] - a[None]
        h = np.clip(np.sum(ap * ab[None], axis=-1) / ab2, 0.0, 1.0)
        d_caps = np.linalg.norm(ap - h[..., None] * ab[None], axis=-1) - self.capsule_radius
        rel = p[:, None, :] - self.ellipsoid_center[f][None]
        local = np.einsum('eij,nei->nej', self.ellipsoid_axes[f], rel) / self.ellipsoid_radii
        d_ell = np.linalg.norm(local, axis=-1) - 1.0
        return np.concatenate([d_caps, d_ell], axis=1)

    def contains(self, points_in_world, frame: int) -> np.ndarray:
        """Whether world points lie inside the body in ``frame``.

        Parameters
        ----------
        points_in_world : array-like, shape (N, 3)
            Points in the world frame (m), e.g. voxel centres
            ``grid_min + (index + 0.5) * voxel_size``.
        frame : int
            0-based frame of the clip.

        Returns
        -------
        ndarray of bool, shape (N,)
        """
        p = np.asarray(points_in_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f'points_in_world must have shape (N, 3), got {p.shape}')
        out = np.zeros(p.shape[0], dtype=bool)
        step = 65536
        for i in range(0, out.size, step):
            out[i:i + step] = np.any(self.part_distance(p[i:i + step], frame) <= 0.0, axis=1)
        return out

    # -- storage ----------------------------------------------------------------------------------
    def save(self, path: os.PathLike | str) -> None:
        """Write an ``.npz`` (atomically) readable by :meth:`load`."""
        path = Path(path)
        tmp = path.with_name(path.name + '.part.npz')
        np.savez_compressed(
            tmp, capsule_a=self.capsule_a, capsule_b=self.capsule_b,
            capsule_radius=self.capsule_radius, ellipsoid_center=self.ellipsoid_center,
            ellipsoid_axes=self.ellipsoid_axes, ellipsoid_radii=self.ellipsoid_radii,
            keypoints=self.keypoints, fps=np.float64(self.fps),
            capsule_names=np.array(self.capsule_names),
            ellipsoid_names=np.array(self.ellipsoid_names),
            keypoint_names=np.array(KEYPOINT_NAMES))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: os.PathLike | str) -> Body:
        """Read a body written by :meth:`save`; ``ValueError`` names the file and the problem."""
        path = Path(path)
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f'{path}: cannot read body geometry ({exc})') from None
        with data:
            need = ('capsule_a', 'capsule_b', 'capsule_radius', 'ellipsoid_center',
                    'ellipsoid_axes', 'ellipsoid_radii', 'keypoints', 'fps')
            missing = [k for k in need if k not in data.files]
            if missing:
                raise ValueError(f'{path}: missing arrays {", ".join(missing)}')
            body = cls(capsule_a=data['capsule_a'], capsule_b=data['capsule_b'],
                       capsule_radius=data['capsule_radius'],
                       ellipsoid_center=data['ellipsoid_center'],
                       ellipsoid_axes=data['ellipsoid_axes'],
                       ellipsoid_radii=data['ellipsoid_radii'], keypoints=data['keypoints'],
                       fps=float(data['fps']),
                       capsule_names=tuple(str(x) for x in data['capsule_names']),
                       ellipsoid_names=tuple(str(x) for x in data['ellipsoid_names']))
        F = body.capsule_a.shape[0]
        nc, ne = body.capsule_radius.shape[0], body.ellipsoid_radii.shape[0]
        shapes = {'capsule_a': (F, nc, 3), 'capsule_b': (F, nc, 3),
                  'ellipsoid_center': (F, ne, 3), 'ellipsoid_axes': (F, ne, 3, 3),
                  'ellipsoid_radii': (ne, 3), 'keypoints': (F, len(KEYPOINT_NAMES), 3)}
        for key, shape in shapes.items():
            if getattr(body, key).shape != shape:
                raise ValueError(f'{path}: {key} has shape {getattr(body, key).shape}, '
                                 f'expected {shape}')
        return body


def load_body(path: os.PathLike | str) -> Body:
    """Read ``ground_truth_body.npz``; see :meth:`Body.contains` to voxelise it."""
    return Body.load(path)
