"""Reading back what ``occ-mocap run`` wrote and what its input bag holds, frame by frame.

Used by ``occ-mocap overlay`` and ``occ-mocap consistency``: both put the tracked skeleton next
to the images it came from.

- :func:`run_keypoints`: the 15 keypoints per capture stamp (m, world, z up) from
  ``OUT/keypoints.csv``, or from ``OUT/keypoints.trc`` + ``OUT/frames.csv`` for runs written
  before the CSV existed (turned back from y up when ``summary.json`` says so).
- :func:`run_states`: the tracker state per stamp (``frames.csv``).
- :func:`run_voxels`: the occupied voxel centres per stamp (``/occupancy/points`` of
  ``OUT/output.mcap``).
- :class:`BagFrames`: the cameras (from ``/camN/camera_info``), the background frames and the
  capture frames of a bag, decoded only for the stamps asked for.

The 14 bones drawn and measured join the keypoints as :data:`BONES` says.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from occ_msgs_py import topics
from occ_msgs_py.conversions import camera_info_to_model, image_to_numpy, image_to_rgb
from occ_tools.bagio import bag_info, message_class, read_raw

_K = {n: i for i, n in enumerate(topics.KEYPOINT_NAMES)}
#: Bones between keypoints: (name, from, to) with keypoint indices into KEYPOINT_NAMES.
BONES = tuple((f'{a}-{b}', _K[a], _K[b]) for a, b in (
    ('pelvis', 'neck'), ('neck', 'head'),
    ('neck', 'l_shoulder'), ('l_shoulder', 'l_elbow'), ('l_elbow', 'l_wrist'),
    ('neck', 'r_shoulder'), ('r_shoulder', 'r_elbow'), ('r_elbow', 'r_wrist'),
    ('pelvis', 'l_hip'), ('l_hip', 'l_knee'), ('l_knee', 'l_ankle'),
    ('pelvis', 'r_hip'), ('r_hip', 'r_knee'), ('r_knee', 'r_ankle')))


def bone_samples(keypoints, per_bone: int = 11) -> np.ndarray:
    """Points along every bone, shape (len(BONES), per_bone, 3), ends included; NaN where a
    keypoint is missing."""
    kp = np.asarray(keypoints, dtype=np.float64)
    s = np.linspace(0.0, 1.0, per_bone)[None, :, None]
    a = kp[[b[1] for b in BONES]][:, None, :]
    b = kp[[b[2] for b in BONES]][:, None, :]
    return a + s * (b - a)


def _need(path: Path) -> Path:
    if not path.is_file():
        raise ValueError(f'{path} not found (is {path.parent} an occ-mocap run output?)')
    return path


def run_keypoints(out_dir) -> dict[int, np.ndarray]:
    """``{stamp_ns: (15, 3) keypoints in m}`` for the frames with a pose."""
    out_dir = Path(out_dir)
    csv_path = out_dir / 'keypoints.csv'
    names = topics.KEYPOINT_NAMES
    result = {}
    if csv_path.is_file():
        with open(csv_path, newline='') as f:
            rows = list(csv.DictReader(f))
        cols = [f'{n}_{a}' for n in names for a in 'xyz']
        if rows and not set(cols + ['stamp_ns', 'has_pose']) <= set(rows[0]):
            raise ValueError(f'{csv_path}: needs columns stamp_ns, has_pose and '
                             '<keypoint>_x/_y/_z')
        for k, r in enumerate(rows, start=2):
            if r['has_pose'] != '1':
                continue
            try:
                result[int(r['stamp_ns'])] = np.array([float(r[c]) for c in cols]).reshape(-1, 3)
            except ValueError:
                raise ValueError(f'{csv_path}:{k}: a field is not a number') from None
        return result
    from occ_tools.evaluate import trc_axes
    from occ_tools.pipeline.outputs import read_frames_csv
    from occ_tools.trc import read_trc, yup_to_zup

    trc = read_trc(_need(out_dir / 'keypoints.trc'))
    rows = read_frames_csv(_need(out_dir / 'frames.csv'))
    if len(rows) != len(trc.times) or 'stamp_ns' not in (rows[0] if rows else {}):
        raise ValueError(f'{out_dir}: frames.csv and keypoints.trc do not match row for row')
    pos = trc.in_metres()
    if trc_axes(out_dir) == 'yup':
        pos = yup_to_zup(pos)
    for r, p in zip(rows, pos, strict=True):
        if r.get('has_pose') == '1' and np.isfinite(p).any():
            result[int(r['stamp_ns'])] = p
    return result


def run_states(out_dir) -> dict[int, str]:
    """``{stamp_ns: tracker state}`` from ``frames.csv`` (empty when there is none)."""
    path = Path(out_dir) / 'frames.csv'
    if not path.is_file():
        return {}
    from occ_tools.pipeline.outputs import read_frames_csv

    return {int(r['stamp_ns']): r['state'] for r in read_frames_csv(path) if r.get('stamp_ns')}


def run_voxels(out_dir, stamps=None) -> dict[int, np.ndarray]:
    """``{stamp_ns: (N, 3) voxel centres}`` from ``/occupancy/points`` in ``output.mcap``."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from occ_msgs_py.conversions import pointcloud2_xyz

    path = _need(Path(out_dir) / 'output.mcap')
    cls = message_class('sensor_msgs/msg/PointCloud2')
    want = None if stamps is None else set(stamps)
    out = {}
    with open(path, 'rb') as f:
        for _schema, _channel, message in make_reader(f).iter_messages(
                topics=[topics.OCCUPANCY_POINTS_TOPIC]):
            msg = deserialize_message(message.data, cls)
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if want is None or stamp in want:
                out[stamp] = pointcloud2_xyz(msg)
    return out


class BagFrames:
    """The cameras, backgrounds and capture frames of a bag (see the module docstring).

    Attributes
    ----------
    cameras : list of CameraModel
        From the first ``/camN/camera_info`` of each camera, named ``camN``.
    stamps : list of int
        Capture stamps (ns), ascending.
    has_silhouettes, has_backgrounds : bool
    """

    def __init__(self, bag_dir):
        self.bag_dir = Path(bag_dir)
        info = bag_info(self.bag_dir)
        names = {t.name for t in info.topics}
        self.indices = sorted(int(t.name[4:].split('/')[0]) for t in info.topics
                              if t.name.startswith('/cam') and t.name.endswith('/camera_info'))
        if not self.indices:
            raise ValueError(f'{self.bag_dir}: no /camN/camera_info topic: not a camera bag')
        missing = [topics.image_topic(k) for k in self.indices
                   if topics.image_topic(k) not in names]
        if missing:
            raise ValueError(f'{self.bag_dir}: no {missing[0]}')
        self.has_silhouettes = all(topics.silhouette_topic(k) in names for k in self.indices)
        self.has_backgrounds = all(topics.background_topic(k) in names for k in self.indices)
        self.cameras = [None] * len(self.indices)
        cls = message_class('sensor_msgs/msg/CameraInfo')
        from rclpy.serialization import deserialize_message

        info_topics = [topics.camera_info_topic(k) for k in self.indices]
        for topic, _type, _t, data in read_raw(self.bag_dir, topics=info_topics):
            k = info_topics.index(topic)
            if self.cameras[k] is None:
                self.cameras[k] = camera_info_to_model(deserialize_message(data, cls),
                                                       name=topics.camera_name(self.indices[k]))
            if all(c is not None for c in self.cameras):
                break
        first = topics.image_topic(self.indices[0])
        self.stamps = sorted({t for _tp, _ty, t, _d in read_raw(self.bag_dir, topics=[first])})

    def backgrounds(self, count: int) -> list[list[np.ndarray]]:
        """The first ``count`` background frames of every camera (RGB)."""
        from rclpy.serialization import deserialize_message

        cls = message_class('sensor_msgs/msg/Image')
        names = [topics.background_topic(k) for k in self.indices]
        frames = [[] for _ in names]
        for topic, _type, _t, data in read_raw(self.bag_dir, topics=names):
            k = names.index(topic)
            if len(frames[k]) < count:
                frames[k].append(np.array(image_to_rgb(deserialize_message(data, cls))))
            if all(len(f) >= count for f in frames):
                break
        return frames

    def frames(self, stamps=None, silhouettes: bool = False):
        """Yield ``(stamp, images)`` per capture stamp asked for (all by default), in order:
        RGB images, or with ``silhouettes`` the masks (bool, True = foreground)."""
        from rclpy.serialization import deserialize_message

        cls = message_class('sensor_msgs/msg/Image')
        want = set(self.stamps if stamps is None else stamps)
        names = [(topics.silhouette_topic(k) if silhouettes else topics.image_topic(k))
                 for k in self.indices]
        current, images = None, {}
        for topic, _type, t, data in read_raw(self.bag_dir, topics=names):
            if t not in want:
                continue
            if current is not None and t != current:
                yield current, self._assemble(current, images)
                images = {}
            current = t
            msg = deserialize_message(data, cls)
            images[names.index(topic)] = (image_to_numpy(msg) > 127 if silhouettes
                                          else np.array(image_to_rgb(msg)))
        if current is not None:
            yield current, self._assemble(current, images)

    def _assemble(self, stamp, images: dict) -> list:
        if len(images) != len(self.indices):
            missing = [topics.camera_name(self.indices[k]) for k in range(len(self.indices))
                       if k not in images]
            raise ValueError(f'{self.bag_dir}: frame {stamp / 1e9:.3f} s lacks '
                             f'{", ".join(missing)}')
        return [np.squeeze(images[k]) for k in range(len(self.indices))]
