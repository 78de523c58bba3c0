"""Reading and writing rosbag2 directories holding one chunk-compressed MCAP file.

Messages are serialised with rclpy's own CDR serialiser (``rclpy.serialization``; it needs no
running ROS graph) and written with the ``mcap`` library (``ros2msg`` schemas from the rosbags
Jazzy type store, zstd chunk compression); bags are read with ``rosbags``. A bag opens with
``ros2 bag``, the ``mcap`` Python library, ``rosbags`` and Foxglove.

Writing is atomic: :class:`McapWriter` (one MCAP file, such as ``occ-mocap run``'s
``output.mcap``) and :class:`AtomicBagWriter` (a bag directory around one :class:`McapWriter`)
write into ``<name>.part-<pid>`` next to the target and rename it when closed without error. An
exception (Ctrl-C included) removes the ``.part`` file or folder; a killed process leaves it
behind under that name, which no tool takes for a finished bag (``metadata.yaml`` is written
last).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import storage_mcap as _rosbags_mcap
from rosbags.typesys import Stores, get_typestore

from occ_msgs_py.fileio import write_text_atomic

_TYPESTORE = None
#: Keys of a bag's rosbag2 ``custom_data`` that say where it came from (written by
#: ``occ-replay convert``; ``occ-mocap eval`` checks them against the sequence it is given).
SEQUENCE_KEY = 'occ_mocap.sequence'
FRAMES_KEY = 'occ_mocap.frames'


def _zstd_chunk(data: bytes, size: int) -> bytes:
    """One MCAP zstd chunk decompressed in one call into a buffer of its size (the frame's
    recorded content size, or the chunk record's ``size`` where the frame has none). A chunk of
    several zstd frames (valid, though no writer we know makes one) comes out short from that
    call, which stops at the first frame: it goes through rosbags' own decompressor."""
    # a decompressor per call: rosbags may read on several threads, and one is not shareable
    out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if len(out) != size and _ROSBAGS_ZSTD is not None:
        out = _ROSBAGS_ZSTD(data, size)
    return out


def use_fast_zstd() -> bool:
    """Make rosbags' MCAP reader decompress zstd chunks with :func:`_zstd_chunk`; True when it
    does (rosbags 0.10-0.11 look the decompressor up in ``storage_mcap.DECOMPRESSORS``).

    rosbags calls ``backports.zstd.decompress``, which grows its output in a Python loop: a
    1.36 MB image chunk took 3.1 ms against 1.2 ms in one call (this project's 2-core machine),
    and the player spent half its CPU there. rosbags still checks the size and the CRC.
    """
    global _ROSBAGS_ZSTD
    table = getattr(_rosbags_mcap, 'DECOMPRESSORS', None)
    if not isinstance(table, dict) or 'zstd' not in table:
        return False    # another rosbags: its own decompressor stays
    if table['zstd'] is not _zstd_chunk:
        _ROSBAGS_ZSTD = table['zstd']
    table['zstd'] = _zstd_chunk
    return True


#: rosbags' own zstd decompressor, for the chunks :func:`_zstd_chunk` hands back to it.
_ROSBAGS_ZSTD = None


FAST_ZSTD = use_fast_zstd()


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


def starts_with_header(msgtype: str) -> bool:
    """Whether messages of ``msgtype`` begin with a ``std_msgs/Header`` (stamp first in CDR)."""
    fields = typestore().fielddefs.get(msgtype)
    return bool(fields and fields[1] and fields[1][0][0] == 'header'
                and fields[1][0][1][1] == 'std_msgs/msg/Header')


def cdr_byte_order(data, need: int = 4) -> str:
    """The struct byte order of CDR bytes (``<`` or ``>``) from their encapsulation header;
    ``ValueError`` for data shorter than ``need`` bytes or an unknown encapsulation."""
    if len(data) < need or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError('not a CDR message with a header stamp')
    return '<' if data[1] == 1 else '>'


def header_stamp_ns(data, offset: int = 0) -> int:
    """The ``header.stamp`` (ns) of CDR bytes of a message whose body, ``offset`` bytes after
    the 4-byte encapsulation header (a multiple of 4), starts with a ``std_msgs/Header``: int32
    ``sec``, uint32 ``nanosec``, in the encapsulation's byte order. Read without
    deserialising the message (``ValueError`` as :func:`shift_header_stamp`)."""
    import struct

    order = cdr_byte_order(data, 12 + offset)
    sec, nanosec = struct.unpack_from(order + 'iI', data, 4 + offset)
    return sec * 1_000_000_000 + nanosec


def shift_header_stamp(data: bytes, shift_ns: int) -> bytes:
    """CDR bytes of a message that starts with a ``std_msgs/Header``, its ``header.stamp``
    moved by ``shift_ns`` (the stamp is the first field after the 4-byte encapsulation
    header: int32 ``sec``, uint32 ``nanosec``, in the encapsulation's byte order).

    Raises ``ValueError`` for data too short or an unknown encapsulation.
    """
    import struct

    total = header_stamp_ns(data) + int(shift_ns)
    order = cdr_byte_order(data)
    if total < 0:
        raise ValueError(f'shifted stamp {total} ns is negative')
    out = bytearray(data)
    struct.pack_into(order + 'iI', out, 4, total // 1_000_000_000, total % 1_000_000_000)
    return bytes(out)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_parts(path) -> list[Path]:
    """Remove ``<name>.part-<pid>`` files and folders beside ``path`` left by a writer process
    that no longer runs (a killed ``occ-replay convert`` or ``occ-mocap run``); returns them."""
    path = Path(path)
    removed = []
    for part in path.parent.glob(f'{path.name}.part-*'):
        pid = part.name.rsplit('-', 1)[-1]
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        if part.is_dir():
            shutil.rmtree(part, ignore_errors=True)
        else:
            part.unlink(missing_ok=True)
        removed.append(part)
    return removed


class BagExistsError(FileExistsError):
    pass


#: MCAP chunk compressions the writers offer. Read back per 8-camera 780x582 frame set on the
#: 2-core machine: zstd 20.5 ms, lz4 8.7 ms (1.26 GB/s), none a copy; sizes 0.48, 0.79 and 1 of
#: the raw images. Reading a whole 208-frame bag with rosbags (CRC checks included): none 1.2 s,
#: lz4 2.15 s, zstd 3.66 s of CPU (``occ-replay convert --compression``, default none).
COMPRESSIONS = ('zstd', 'lz4', 'none')


def _check_compression(compression: str) -> None:
    if compression not in COMPRESSIONS:
        raise ValueError(f'compression must be one of {COMPRESSIONS}, got {compression!r}')


class McapWriter:
    """One ROS 2 MCAP file, written atomically: the only MCAP writer of the project.

    Profile ``ros2``, one ``ros2msg`` schema per message type (from the rosbags Jazzy type store),
    ``cdr`` channels, compressed chunks (zstd by default): the file opens in Foxglove, with the
    ``mcap`` library, in ``rosbags`` and, inside a bag directory (:class:`AtomicBagWriter`), in
    ``ros2 bag``. The data goes to ``<name>.part-<pid>`` beside ``path`` and is renamed to
    ``path`` by :meth:`close`; :meth:`abort` (or an exception in a ``with`` block) removes it, so
    no file under the final name is ever partial.

    Parameters
    ----------
    path : path-like
        Final file name.
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression (:data:`COMPRESSIONS`).
    """

    def __init__(self, path, compression: str = 'zstd'):
        from mcap.writer import CompressionType, Writer

        _check_compression(compression)
        self.path = Path(path)
        self.tmp = self.path.with_name(f'{self.path.name}.part-{os.getpid()}')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_parts(self.path)
        self._file = open(self.tmp, 'wb')
        self._writer = Writer(self._file, compression={
            'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
            'none': CompressionType.NONE}[compression])
        self._writer.start(profile='ros2', library='occ-mocap')
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.msgtypes: dict[str, str] = {}
        self._sequence = 0
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    def add_topic(self, topic: str, msgtype: str) -> int:
        """Register ``topic`` of type ``pkg/msg/Name`` (once); returns its channel id."""
        if topic in self._channels:
            return self._channels[topic]
        if msgtype not in self._schemas:
            try:
                msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
            except KeyError:
                raise ValueError(f'no ros2msg definition for {msgtype} in the Jazzy type store'
                                 ) from None
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding='ros2msg', data=msgdef.encode())
        # rosbag2 reads the offered QoS from the channel metadata (none recorded: defaults)
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[msgtype],
            metadata={'offered_qos_profiles': ''})
        self.msgtypes[topic] = msgtype
        self.counts[topic] = 0
        return self._channels[topic]

    def write_raw(self, topic: str, data: bytes, log_time_ns: int,
                  publish_time_ns: int | None = None) -> None:
        """Store CDR bytes on a registered topic; ``publish_time`` defaults to ``log_time``."""
        if topic not in self._channels:
            raise ValueError(f'topic {topic} was not added to {self.path}')
        log_time_ns = int(log_time_ns)
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, data=bytes(data),
                                 publish_time=log_time_ns if publish_time_ns is None
                                 else int(publish_time_ns), sequence=self._sequence)
        self._sequence += 1
        self.counts[topic] += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)

    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None
              ) -> None:
        """Serialise an rclpy message (registering its topic on first use) and store it."""
        if topic not in self._channels:
            self.add_topic(topic, msgtype_name(msg))
        self.write_raw(topic, serialize_message(msg), log_time_ns, publish_time_ns)

    def close(self) -> Path:
        """Finish the file and rename it to its final name."""
        try:
            self._writer.finish()
            self._file.close()
        except BaseException:
            self.abort()
            raise
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the partial file."""
        try:
            self._file.close()
        finally:
            self.tmp.unlink(missing_ok=True)


def _bag_metadata(file_name: str, mcap: McapWriter, custom_data: dict | None = None) -> dict:
    """``metadata.yaml`` of a rosbag2 directory holding one MCAP file (format version 9)."""
    count = sum(mcap.counts.values())
    start = mcap.start_ns or 0
    duration = max(0, (mcap.end_ns or 0) - start)
    store = typestore()
    return {'rosbag2_bagfile_information': {
        'version': 9,
        'storage_identifier': 'mcap',
        'relative_file_paths': [file_name],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': topic, 'type': msgtype, 'serialization_format': 'cdr',
                                'offered_qos_profiles': [],
                                'type_description_hash': store.hash_rihs01(msgtype)},
             'message_count': mcap.counts[topic]}
            for topic, msgtype in mcap.msgtypes.items()],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': {str(k): str(v) for k, v in custom_data.items()} if custom_data else None,
        'ros_distro': 'jazzy',
    }}


class AtomicBagWriter:
    """Context manager writing a rosbag2 directory (one MCAP file, :class:`McapWriter`) atomically.

    The directory is built as ``<name>.part-<pid>`` beside ``bag_dir`` (data file
    ``<name>_0.mcap``, as ``ros2 bag record`` names it, then ``metadata.yaml``) and renamed to
    ``bag_dir`` when the ``with`` block ends without error; an exception removes it.

    Parameters
    ----------
    bag_dir : path
        Final directory of the bag. Must not exist unless ``overwrite``.
    overwrite : bool
        Replace an existing bag (only once the new one is complete).
    compression : {'zstd', 'lz4', 'none'}
        MCAP chunk compression (:data:`COMPRESSIONS`).
    custom_data : dict of str to str, optional
        rosbag2's ``custom_data`` of ``metadata.yaml`` (e.g. the sequence a bag was made from,
        :func:`bag_custom_data` reads it back).
    """

    def __init__(self, bag_dir, overwrite: bool = False, compression: str = 'zstd',
                 custom_data: dict | None = None):
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists() and not overwrite:
            raise BagExistsError(f'{self.bag_dir} exists; pass --force to overwrite it')
        self.overwrite = overwrite
        _check_compression(compression)   # before anything is written, not at __enter__
        self.compression = compression
        self.custom_data = dict(custom_data or {})
        self.tmp_dir = self.bag_dir.with_name(f'{self.bag_dir.name}.part-{os.getpid()}')
        self.file_name = f'{self.bag_dir.name}_0.mcap'
        self._mcap: McapWriter | None = None

    @property
    def counts(self) -> dict[str, int]:
        return self._mcap.counts if self._mcap is not None else {}

    def __enter__(self):
        self.bag_dir.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_parts(self.bag_dir)
        if self.tmp_dir.exists():
            shutil.rmtree(self.tmp_dir)
        self.tmp_dir.mkdir()
        self._mcap = McapWriter(self.tmp_dir / self.file_name, compression=self.compression)
        return self

    def add_topic(self, topic: str, msgtype: str) -> int:
        return self._mcap.add_topic(topic, msgtype)

    def write(self, topic: str, msg, stamp_ns: int) -> None:
        """Serialise an rclpy message and store it at ``stamp_ns`` (log time = capture stamp)."""
        self._mcap.write(topic, msg, stamp_ns)

    def write_raw(self, topic: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        """Store CDR bytes of type ``msgtype`` (registering the topic on first use)."""
        self._mcap.add_topic(topic, msgtype)
        self._mcap.write_raw(topic, data, stamp_ns)

    def __exit__(self, exc_type, exc, tb):
        import yaml

        if exc_type is not None:
            self._mcap.abort()
            shutil.rmtree(self.tmp_dir, ignore_errors=True)
            return False
        try:
            self._mcap.close()
            write_text_atomic(self.tmp_dir / 'metadata.yaml',
                              yaml.safe_dump(_bag_metadata(self.file_name, self._mcap,
                                                           self.custom_data),
                                             sort_keys=False))
        except BaseException:
            shutil.rmtree(self.tmp_dir, ignore_errors=True)
            raise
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
    """What a bag holds; ``start_ns`` and ``end_ns`` are the log times of its first and last
    message (ns)."""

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
        raise FileNotFoundError(f'{bag_dir}: no such bag directory'
                                + (' (info reads .mcap files too)' if bag_dir.is_file() else ''))
    if not (bag_dir / 'metadata.yaml').is_file():
        raise ValueError(f'{bag_dir}: not a rosbag2 directory (no metadata.yaml)')
    return bag_dir


def bag_custom_data(bag_dir) -> dict[str, str]:
    """rosbag2's ``custom_data`` of a bag directory (empty for a single file or none)."""
    import yaml

    meta_path = Path(bag_dir) / 'metadata.yaml'
    if not meta_path.is_file():
        return {}
    meta = yaml.safe_load(meta_path.read_text()) or {}
    data = meta.get('rosbag2_bagfile_information', {}).get('custom_data') or {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def _storage_identifier(bag_dir: Path) -> str:
    import yaml

    meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text()) or {}
    return str(meta.get('rosbag2_bagfile_information', {}).get('storage_identifier', ''))


def mcap_file_info(path) -> BagInfo:
    """:class:`BagInfo` of one ``.mcap`` file (no bag directory around it), from its summary;
    ``ValueError`` naming the file when it has none (a truncated file)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    try:
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
    except (McapError, OSError, ValueError) as exc:
        raise ValueError(f'{path}: not a readable MCAP file ({exc})') from None
    if summary is None or summary.statistics is None:
        raise ValueError(f'{path}: the MCAP file has no summary (an interrupted write?)')
    stats = summary.statistics
    schemas = summary.schemas
    counts = stats.channel_message_counts
    topics = tuple(sorted(
        (TopicInfo(ch.topic, schemas[ch.schema_id].name if ch.schema_id in schemas else '',
                   int(counts.get(cid, 0))) for cid, ch in summary.channels.items()),
        key=lambda t: t.name))
    return BagInfo(path=path, topics=topics, start_ns=int(stats.message_start_time),
                   end_ns=int(stats.message_end_time), message_count=int(stats.message_count),
                   storage='mcap (single file)', size_bytes=path.stat().st_size)


class BagReadError(ValueError):
    """A bag that cannot be read to its end (a truncated or corrupt file)."""


def _unreadable(bag_dir, exc) -> BagReadError:
    what = ' '.join(str(exc).split())     # one line: rosbags quotes YAML excerpts
    if len(what) > 300:
        what = what[:300] + ' ...'
    return BagReadError(f'{bag_dir}: cannot read the bag ({type(exc).__name__}: {what}); '
                        f'"occ-replay recover {bag_dir}" salvages its complete chunks')


def bag_info(bag_dir) -> BagInfo:
    """What a bag holds: a rosbag2 directory, or one ``.mcap`` file."""
    if Path(bag_dir).is_file() and Path(bag_dir).suffix == '.mcap':
        return mcap_file_info(bag_dir)
    bag_dir = _check_bag_dir(bag_dir)
    try:
        return _bag_dir_info(bag_dir)
    except Exception as exc:  # the third-party reader's every failure is a bad file here
        raise _unreadable(bag_dir, exc) from None


def _bag_dir_info(bag_dir: Path) -> BagInfo:
    with Reader(bag_dir) as reader:
        topics = tuple(sorted(
            (TopicInfo(c.topic, c.msgtype, c.msgcount) for c in reader.connections),
            key=lambda t: t.name))
        size = sum(p.stat().st_size for p in bag_dir.iterdir() if p.is_file())
        return BagInfo(path=bag_dir, topics=topics, start_ns=reader.start_time,
                       end_ns=reader.end_time - 1 if reader.message_count else reader.end_time,
                       message_count=reader.message_count,
                       storage=_storage_identifier(bag_dir), size_bytes=size)


def read_raw(bag_dir, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield ``(topic, msgtype, log_time_ns, cdr_bytes)`` in log-time order."""
    bag_dir = _check_bag_dir(bag_dir)
    try:
        with Reader(bag_dir) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for conn, timestamp, data in reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, timestamp, bytes(data)
    except Exception as exc:  # ReaderError, McapError, a corrupt length (MemoryError), ...
        raise _unreadable(bag_dir, exc) from None


def recover(bag, out_dir, overwrite: bool = False) -> dict:
    """Salvage the complete chunks of a truncated or corrupt bag into a new bag directory.

    Reads the MCAP data file (``bag`` is a bag directory or one ``.mcap`` file) record by
    record, as ``mcap recover`` does, keeps every message of every chunk that reads back whole
    (its CRC checked) and writes them to ``out_dir`` (an :class:`AtomicBagWriter` bag). Returns
    ``{'messages', 'topics' (count per topic), 'error' (what stopped the reading, or None)}``.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    bag = Path(bag)
    if bag.is_dir():
        files = sorted(bag.glob('*.mcap'))
        if not files:
            raise ValueError(f'{bag}: no .mcap file in the bag directory')
        data_file = files[0]
    elif bag.is_file():
        data_file = bag
    else:
        raise FileNotFoundError(f'{bag}: no such bag')
    schemas, channels = {}, {}
    error = None
    counts: dict[str, int] = {}
    with open(data_file, 'rb') as f, AtomicBagWriter(out_dir, overwrite=overwrite) as out:
        records = StreamReader(f, skip_magic=False).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, ValueError, OSError) as exc:   # the truncated part
                error = f'{type(exc).__name__}: {exc}' if str(exc) else type(exc).__name__
                break
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas.get(record.schema_id, ''))
            elif isinstance(record, Message) and record.channel_id in channels:
                topic, msgtype = channels[record.channel_id]
                if not msgtype:
                    continue
                out.write_raw(topic, msgtype, record.data, record.log_time)
                counts[topic] = counts.get(topic, 0) + 1
    return {'messages': sum(counts.values()), 'topics': counts, 'error': error,
            'source': str(data_file)}


def read_messages(bag_dir, topics=None):
    """Yield ``(topic, log_time_ns, rclpy message)`` in log-time order."""
    classes = {}
    for topic, msgtype, t, data in read_raw(bag_dir, topics):
        cls = classes.get(msgtype) or classes.setdefault(msgtype, message_class(msgtype))
        yield topic, t, deserialize_message(data, cls)
