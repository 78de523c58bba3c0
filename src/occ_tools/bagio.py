"""Reading and writing rosbag2 directories holding one chunk-compressed MCAP file.

Messages are serialised with rclpy's own CDR serialiser (``rclpy.serialization``; it needs no
running ROS graph) and stored with ``rosbags`` (storage plugin MCAP, ``ros2msg`` schemas from its
Jazzy type store, zstd chunk compression), so the bag opens with ``ros2 bag``, the ``mcap`` Python
library, ``rosbags`` and Foxglove.

Writing is atomic: :class:`AtomicBagWriter` writes into ``<name>.part-<pid>`` next to the target
and renames it when closed without error. An exception (Ctrl-C included) removes the ``.part``
folder; a killed process leaves it behind under that name, which no tool takes for a finished
bag (``metadata.yaml`` is written last, by ``close``).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

_TYPESTORE = None


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def msgtype_name(msg_or_class) -> str:
    """``sensor_msgs/msg/Image`` for an rclpy message (instance or class)."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'


def message_class(msgtype: str):
    """The rclpy class for ``pkg/msg/Name``; ValueError when it is not installed."""
    try:
        package, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise ValueError(f'message type "{msgtype}" is not available in this environment') from None


class BagExistsError(FileExistsError):
    pass


class AtomicBagWriter:
    """Context manager writing a rosbag2 (MCAP) directory atomically.

    Parameters
    ----------
    bag_dir : path
        Final directory of the bag. Must not exist unless ``overwrite``.
    overwrite : bool
        Replace an existing bag (only once the new one is complete).
    compress : bool
        zstd-compress the MCAP chunks.
    """

    def __init__(self, bag_dir, overwrite: bool = False, compress: bool = True):
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists() and not overwrite:
            raise BagExistsError(f'{self.bag_dir} exists; pass --force to overwrite it')
        self.overwrite = overwrite
        self.compress = compress
        self.tmp_dir = self.bag_dir.with_name(f'{self.bag_dir.name}.part-{os.getpid()}')
        self._writer = None
        self._connections = {}
        self.counts = {}

    def __enter__(self):
        self.bag_dir.parent.mkdir(parents=True, exist_ok=True)
        if self.tmp_dir.exists():
            shutil.rmtree(self.tmp_dir)
        self._writer = Writer(self.tmp_dir, version=9, storage_plugin=StoragePlugin.MCAP)
        if self.compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        return self

    def add_topic(self, topic: str, msgtype: str):
        if topic in self._connections:
            return self._connections[topic]
        conn = self._writer.add_connection(topic, msgtype, typestore=typestore())
        self._connections[topic] = conn
        self.counts[topic] = 0
        return conn

    def write(self, topic: str, msg, stamp_ns: int) -> None:
        """Serialise an rclpy message and store it at ``stamp_ns`` (log time = capture stamp)."""
        conn = self._connections.get(topic) or self.add_topic(topic, msgtype_name(msg))
        self._writer.write(conn, int(stamp_ns), serialize_message(msg))
        self.counts[topic] += 1

    def write_raw(self, topic: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        conn = self._connections.get(topic) or self.add_topic(topic, msgtype)
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] += 1

    def __exit__(self, exc_type, exc, tb):
        try:
            self._writer.close()
        except Exception:
            if exc_type is None:
                shutil.rmtree(self.tmp_dir, ignore_errors=True)
                raise
        if exc_type is not None:
            shutil.rmtree(self.tmp_dir, ignore_errors=True)
            return False
        if self.bag_dir.exists():
            old = self.bag_dir.with_name(f'{self.bag_dir.name}.old-{os.getpid()}')
            os.replace(self.bag_dir, old)
            os.replace(self.tmp_dir, self.bag_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp_dir, self.bag_dir)
        return False


@dataclasses.dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    count: int


@dataclasses.dataclass(frozen=True)
class BagInfo:
    path: Path
    topics: tuple[TopicInfo, ...]
    start_ns: int
    end_ns: int
    message_count: int
    storage: str
    size_bytes: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0


def _check_bag_dir(bag_dir) -> Path:
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise FileNotFoundError(f'{bag_dir}: no such bag directory')
    if not (bag_dir / 'metadata.yaml').is_file():
        raise ValueError(f'{bag_dir}: not a rosbag2 directory (no metadata.yaml)')
    return bag_dir


def _storage_identifier(bag_dir: Path) -> str:
    import yaml

    meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text()) or {}
    return str(meta.get('rosbag2_bagfile_information', {}).get('storage_identifier', ''))


def bag_info(bag_dir) -> BagInfo:
    bag_dir = _check_bag_dir(bag_dir)
    with Reader(bag_dir) as reader:
        topics = tuple(sorted(
            (TopicInfo(c.topic, c.msgtype, c.msgcount) for c in reader.connections),
            key=lambda t: t.name))
        size = sum(p.stat().st_size for p in bag_dir.iterdir() if p.is_file())
        return BagInfo(path=bag_dir, topics=topics, start_ns=reader.start_time,
                       end_ns=reader.end_time, message_count=reader.message_count,
                       storage=_storage_identifier(bag_dir), size_bytes=size)


def read_raw(bag_dir, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield ``(topic, msgtype, log_time_ns, cdr_bytes)`` in log-time order."""
    bag_dir = _check_bag_dir(bag_dir)
    with Reader(bag_dir) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, timestamp, data in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, timestamp, bytes(data)


def read_messages(bag_dir, topics=None):
    """Yield ``(topic, log_time_ns, rclpy message)`` in log-time order."""
    classes = {}
    for topic, msgtype, t, data in read_raw(bag_dir, topics):
        cls = classes.get(msgtype) or classes.setdefault(msgtype, message_class(msgtype))
        yield topic, t, deserialize_message(data, cls)
