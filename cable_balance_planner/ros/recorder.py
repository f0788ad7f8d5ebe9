"""
rosbag2-compatible MCAP recording: one bag directory per node run, crash-safe.

The layout and every field follow what rosbag2 Jazzy writes with its MCAP storage plugin
(rosbag2_storage_mcap ``mcap_storage.cpp``, rosbag2_storage ``yaml.hpp`` / ``qos.cpp``,
rosbag2_cpp ``local_message_definition_source.cpp``), so that ``ros2 bag info``,
``ros2 bag play`` and other MCAP / rosbag2 readers open the bags::

    record_dir/NAME/metadata.yaml      rosbag2_bagfile_information, version 9
    record_dir/NAME/NAME_0.mcap        profile 'ros2'

- one Schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg``, data the root
  ``.msg`` text followed, for each dependency (depth first, each once), by a newline, a line
  of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text;
- one Channel per topic: message encoding ``cdr``, metadata ``offered_qos_profiles`` (YAML
  list of maps with string enums, metadata version 9) and ``topic_type_hash`` (RIHS01_...);
- Messages serialized by ``rclpy.serialization.serialize_message``, log and publish time in
  nanoseconds; chunked, no compression (rosbag2's default), with message indexes, chunk
  indexes, Statistics and summary offsets when the file is closed;
- a Metadata record named ``rosbag2`` whose ``serialized_metadata`` is the BagMetadata YAML.

Crash safety: nothing reaches the file between two `BagRecorder.flush` calls (the MCAP writer
writes into memory); a flush closes the current chunk, appends the bytes, fsyncs, and
atomically rewrites ``metadata.yaml``. A ``kill -9`` thus leaves a valid MCAP file without a
summary that ends at the last flush, plus a ``metadata.yaml`` that describes it. A failed
write (ENOSPC, EACCES, ...) truncates the file back to the last flushed byte, keeps the data
in memory for the next flush and raises OSError, so flushed data is never corrupted.
`rebuild_metadata` and `repair_bag` rebuild ``metadata.yaml`` (and, for the latter, the
MCAP summary) from the file alone.
"""

import datetime
import errno
import io
import json
import os
import re
import struct
import sys
import threading

from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, LIBRARY_IDENTIFIER, Writer
import yaml

METADATA_VERSION = 9
STORAGE_IDENTIFIER = 'mcap'
SERIALIZATION_FORMAT = 'cdr'
PROFILE = 'ros2'
ROS_DISTRO = 'jazzy'
METADATA_FILE = 'metadata.yaml'
#: rosbag2's BagMetadata starting_time when the bag holds no message (time_point max)
NO_START_TIME = 2 ** 63 - 1
DEFINITION_SEPARATOR = '=' * 80
LIBRARY = f'cable_balance_planner; {LIBRARY_IDENTIFIER}'

_COMPRESSION = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                'lz4': CompressionType.LZ4}
_MAGIC = b'\x89MCAP0\r\n'

# rosbag2_cpp local_message_definition_source.cpp: field types of a .msg file and the
# includes of an .idl file (applied to the whole text, comments included, as there).
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$')


# --- message types: names, definitions, hashes ---------------------------------------------

def type_name(msg_type):
    """Return the ROS 2 type name ``pkg/msg/Type`` of an rclpy message class."""
    parts = msg_type.__module__.split('.')
    return f'{parts[0]}/{parts[1]}/{msg_type.__name__}'


def share_directories():
    """Return the ``share`` directories to search for interface files (ament prefixes)."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen, out = set(), []
    for prefix in prefixes:
        share = os.path.join(prefix, 'share')
        if share not in seen and os.path.isdir(share):
            seen.add(share)
            out.append(share)
    return out


def _interface_file(name, extension):
    match = _TYPE_NAME.match(name)
    if not match:
        raise LookupError(f'not a ROS 2 type name: {name!r}')
    package, namespace, short = match.group(1), match.group(2) or 'msg', match.group(3)
    for share in share_directories():
        path = os.path.join(share, package, namespace, short + extension)
        if os.path.isfile(path):
            return path
    raise LookupError(f'no {extension} file for {name} in {share_directories()}')


def _read_text(path):
    with open(path, 'rb') as stream:
        return stream.read().decode('utf-8')


def message_definition(name):
    r"""
    Return (encoding, text) of the full definition of type `name`, as rosbag2 records it.

    The text is the root ``.msg`` file followed, for each dependency not yet written
    (sorted, depth first), by ``\n``, a line of 80 ``=``, ``MSG: pkg/Type`` and its
    ``.msg`` file; encoding ``ros2msg``. Without ``.msg`` files the ``.idl`` files are used
    the same way (``IDL: pkg/msg/Type``, encoding ``ros2idl``); without either, ('', '').

    Parameters
    ----------
    name : str
        ``pkg/msg/Type`` (or ``pkg/Type``).

    """
    for fmt, extension, label in (('ros2msg', '.msg', 'MSG'), ('ros2idl', '.idl', 'IDL')):
        try:
            text = _definition_text(name, extension, label)
        except LookupError:
            continue
        return fmt, (text if fmt == 'ros2msg' else _delimiter(label, name) + text)
    return '', ''


def _delimiter(label, name):
    return f'{DEFINITION_SEPARATOR}\n{label}: {name}\n'


def _dependencies(text, extension, package):
    if extension == '.idl':
        return set(_IDL_INCLUDE.findall(text))
    deps = set()
    for field_type in _MSG_FIELD_TYPE.findall(text):
        if field_type in _PRIMITIVE_TYPES:
            continue
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return deps


def _definition_text(root, extension, label, max_depth=50):
    seen = set()

    def append(name, depth):
        if depth <= 0:
            raise RecursionError(f'definition of {root} nests too deep')
        text = _read_text(_interface_file(name, extension))
        result = text
        for dep in sorted(_dependencies(text, extension, name.split('/')[0])):
            if dep not in seen:
                seen.add(dep)
                result += '\n' + _delimiter(label, dep) + append(dep, depth - 1)
        return result

    return append(root, max_depth)


def type_description_hash(name):
    """Return the RIHS01 type hash of `name` from its installed ``.json``, or ''."""
    try:
        path = _interface_file(name, '.json')
        with open(path) as stream:
            hashes = json.load(stream)['type_hashes']
    except (LookupError, OSError, ValueError, KeyError):
        return ''
    full = name if name.count('/') == 2 else name.replace('/', '/msg/', 1)
    for entry in hashes:
        if entry.get('type_name') == full:
            return entry.get('hash_string', '')
    return ''


# --- QoS and metadata YAML -----------------------------------------------------------------

def _policy(value):
    name = getattr(value, 'name', None)
    return name.lower() if isinstance(name, str) else str(value).lower()


def _rmw_time(duration):
    ns = int(getattr(duration, 'nanoseconds', duration))
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_to_dict(qos):
    """
    Return the rosbag2 (metadata version 9) map of one QoS profile.

    Parameters
    ----------
    qos : rclpy.qos.QoSProfile or dict
        A dict is taken as already in rosbag2 form.

    """
    if isinstance(qos, dict):
        return dict(qos)
    return {
        'history': _policy(qos.history),
        'depth': int(qos.depth),
        'reliability': _policy(qos.reliability),
        'durability': _policy(qos.durability),
        'deadline': _rmw_time(qos.deadline),
        'lifespan': _rmw_time(qos.lifespan),
        'liveliness': _policy(qos.liveliness),
        'liveliness_lease_duration': _rmw_time(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


class _Dumper(yaml.SafeDumper):
    """YAML in yaml-cpp's block layout: sequences indented under their key, null as ~."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)


_Dumper.add_representer(
    type(None), lambda dumper, _: dumper.represent_scalar('tag:yaml.org,2002:null', '~'))


def dump_yaml(data):
    """Return `data` as block YAML, keys in insertion order."""
    return yaml.dump(data, Dumper=_Dumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=1 << 16)


def qos_profiles_yaml(profiles):
    """Return the channel metadata value ``offered_qos_profiles`` for a list of profiles."""
    return dump_yaml([qos_to_dict(q) for q in profiles])


def parse_qos_profiles(text):
    """Return the list of QoS maps of an ``offered_qos_profiles`` value ([] when empty)."""
    if isinstance(text, list):
        return text
    if not text or not text.strip():
        return []
    profiles = yaml.safe_load(text)
    return profiles if isinstance(profiles, list) else []


def bag_metadata(file_name, topics, start_ns=None, end_ns=None):
    """
    Return rosbag2's BagMetadata (version 9) for one MCAP file, as a dict.

    Parameters
    ----------
    file_name : str
        The MCAP file name, relative to the bag directory.
    topics : list of dict
        Each with name, type, offered_qos_profiles (list of maps), type_description_hash
        and message_count, in channel order.
    start_ns, end_ns : int, optional
        Smallest and largest message log time; None when there is no message.

    """
    count = sum(t['message_count'] for t in topics)
    if count == 0 or start_ns is None:
        start_ns, duration = NO_START_TIME, 0
    else:
        duration = max(0, end_ns - start_ns)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': STORAGE_IDENTIFIER,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start_ns},
        'message_count': count,
        'topics_with_message_count': [{
            'topic_metadata': {
                'name': t['name'],
                'type': t['type'],
                'serialization_format': t.get('serialization_format', SERIALIZATION_FORMAT),
                'offered_qos_profiles': [qos_to_dict(q) for q in t['offered_qos_profiles']],
                'type_description_hash': t['type_description_hash'],
            },
            'message_count': t['message_count'],
        } for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{
            'path': file_name,
            'starting_time': {'nanoseconds_since_epoch': start_ns},
            'duration': {'nanoseconds': duration},
            'message_count': count,
        }],
        'custom_data': None,
        'ros_distro': os.environ.get('ROS_DISTRO') or ROS_DISTRO,
    }


def write_metadata_file(bag_path, metadata):
    """
    Write ``metadata.yaml`` of `bag_path` atomically (temporary file, fsync, rename).

    Raises
    ------
    OSError
        With the path and the reason; an existing ``metadata.yaml`` is left as it was.

    """
    path = os.path.join(bag_path, METADATA_FILE)
    tmp = os.path.join(bag_path, '.' + METADATA_FILE + '.tmp')
    text = dump_yaml({'rosbag2_bagfile_information': metadata})
    try:
        with open(tmp, 'w') as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
        _fsync_directory(bag_path)
    except OSError as error:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise OSError(error.errno, f'cannot write {path}: {error.strerror}') from error


def _fsync_directory(path):
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# --- writing -------------------------------------------------------------------------------

class _DiskSink:
    """
    Output stream of the MCAP writer: bytes wait in memory until `commit`.

    `tell` counts pending bytes, so the writer's offsets (chunk and message indexes) are the
    offsets the bytes get on disk. A failed commit truncates the file back to the last
    committed byte and keeps the bytes pending.
    """

    def __init__(self, fd, path):
        self.fd, self.path = fd, path
        self.committed = 0
        self.pending = bytearray()

    def write(self, data):
        self.pending += data
        return len(data)

    def tell(self):
        return self.committed + len(self.pending)

    def flush(self):
        pass

    def commit(self):
        if not self.pending:
            return
        data = memoryview(bytes(self.pending))
        try:
            os.lseek(self.fd, self.committed, os.SEEK_SET)
            view = data
            while view:
                view = view[os.write(self.fd, view):]
            os.fsync(self.fd)
        except OSError as error:
            try:
                os.ftruncate(self.fd, self.committed)
            except OSError:
                pass
            raise OSError(error.errno, f'cannot write recording {self.path}: '
                                       f'{error.strerror} (the {len(data)} unsaved bytes are '
                                       'kept and retried at the next flush)') from error
        self.committed += len(data)
        del self.pending[:len(data)]


def _create_bag_directory(record_dir, node_name):
    try:
        os.makedirs(record_dir, exist_ok=True)
    except OSError as error:
        raise OSError(error.errno, f'cannot create record_dir {record_dir}: '
                                   f'{error.strerror}') from error
    stamp = datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
    base = os.path.join(record_dir, f'{node_name}_{stamp}')
    for k in range(1000):
        path = base if k == 0 else f'{base}_{k}'
        try:
            os.mkdir(path)
            return path
        except FileExistsError:
            continue
        except OSError as error:
            raise OSError(error.errno, f'cannot create a bag directory in record_dir '
                                       f'{record_dir}: {error.strerror}') from error
    raise OSError(errno.EEXIST, f'cannot create a bag directory in record_dir {record_dir}: '
                                f'{base}_* all exist')


class BagRecorder:
    """
    Record messages into a new rosbag2 bag directory (MCAP storage) under `record_dir`.

    Thread safe. Call `flush` after each completed plan and `close` at shutdown.

    Parameters
    ----------
    record_dir : str
        Created if missing; the bag goes to ``record_dir/NODE_NAME_YYYYmmdd-HHMMSS[_k]/``.
    node_name : str
        First part of the bag name.
    compression : {'none', 'zstd', 'lz4'}
        Chunk compression; rosbag2's default is none.
    chunk_size : int
        Chunk size (bytes) above which a chunk is closed before the next flush.

    Raises
    ------
    OSError
        If the directory or the files cannot be created, with the path and the reason.

    """

    def __init__(self, record_dir, node_name='cable_balance_planner', *, compression='none',
                 chunk_size=1 << 20):
        if compression not in _COMPRESSION:
            raise ValueError(f'compression must be one of {sorted(_COMPRESSION)}, '
                             f'got {compression!r}')
        self._lock = threading.Lock()
        self.bag_path = _create_bag_directory(record_dir, node_name)
        self.name = os.path.basename(self.bag_path)
        self.file_name = f'{self.name}_0.mcap'
        self.mcap_path = os.path.join(self.bag_path, self.file_name)
        try:
            fd = os.open(self.mcap_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC,
                         0o644)
        except OSError as error:
            raise OSError(error.errno, f'cannot create recording {self.mcap_path}: '
                                       f'{error.strerror}') from error
        self._sink = _DiskSink(fd, self.mcap_path)
        self._writer = Writer(self._sink, chunk_size=chunk_size,
                              compression=_COMPRESSION[compression], index_types=IndexType.ALL,
                              repeat_channels=True, repeat_schemas=True, use_chunking=True,
                              use_statistics=True, use_summary_offsets=True, enable_crcs=True)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas = {}      # type name -> schema id
        self._topics = {}       # topic name -> dict (see bag_metadata) + channel_id, sequence
        self._start_ns = self._end_ns = None
        self._dirty = False     # messages written since the last rosbag2 metadata record
        self._closed = False
        try:
            self._sink.commit()
            _fsync_directory(self.bag_path)
            write_metadata_file(self.bag_path, self.metadata())
        except OSError:
            os.close(fd)
            raise

    def add_topic(self, topic, msg_type, qos_profile):
        """
        Declare a topic: one schema per type, one channel per topic (as rosbag2 does).

        Parameters
        ----------
        topic : str
            Full topic name, e.g. ``/cable_balance_planner/plan_request``.
        msg_type : type
            The rclpy message class.
        qos_profile : rclpy.qos.QoSProfile or dict or list
            The offered QoS profile(s), recorded as ``offered_qos_profiles``.

        """
        name = type_name(msg_type)
        profiles = qos_profile if isinstance(qos_profile, (list, tuple)) else [qos_profile]
        profiles = [qos_to_dict(q) for q in profiles]
        with self._lock:
            self._check_open()
            known = self._topics.get(topic)
            if known is not None:
                if known['type'] != name:
                    raise ValueError(f'topic {topic} is already recorded with type '
                                     f"{known['type']}, not {name}")
                return
            if name not in self._schemas:
                encoding, text = message_definition(name)
                self._schemas[name] = self._writer.register_schema(
                    name=name, encoding=encoding, data=text.encode('utf-8'))
            type_hash = type_description_hash(name)
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=SERIALIZATION_FORMAT,
                schema_id=self._schemas[name],
                metadata={'offered_qos_profiles': qos_profiles_yaml(profiles),
                          'topic_type_hash': type_hash})
            self._topics[topic] = {
                'name': topic, 'type': name, 'offered_qos_profiles': profiles,
                'type_description_hash': type_hash, 'message_count': 0,
                'channel_id': channel_id, 'msg_type': msg_type, 'sequence': 0}

    def write(self, topic, msg, time_ns):
        """
        Add one message (kept in memory until the next `flush`).

        Parameters
        ----------
        topic : str
            A topic declared with `add_topic`.
        msg : object
            An rclpy message of the topic's type (or its CDR bytes).
        time_ns : int
            Receive or publish time, ns since the epoch (log and publish time).

        """
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
        else:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg)
        time_ns = int(time_ns)
        with self._lock:
            self._check_open()
            info = self._topics.get(topic)
            if info is None:
                raise ValueError(f'topic {topic!r} was not declared with add_topic')
            info['sequence'] = (info['sequence'] + 1) & 0xFFFFFFFF
            self._writer.add_message(channel_id=info['channel_id'], log_time=time_ns,
                                     data=data, publish_time=time_ns,
                                     sequence=info['sequence'])
            info['message_count'] += 1
            self._start_ns = time_ns if self._start_ns is None else min(self._start_ns, time_ns)
            self._end_ns = time_ns if self._end_ns is None else max(self._end_ns, time_ns)
            self._dirty = True

    def flush(self):
        """
        Put everything written so far on disk: close the chunk, fsync, rewrite metadata.yaml.

        Raises
        ------
        OSError
            If the disk refuses the data (full, read-only, ...); the file keeps what earlier
            flushes saved and the data is retried at the next flush.

        """
        with self._lock:
            self._check_open()
            self._writer.flush()
            if self._dirty:
                self._add_metadata_record()
            self._sink.commit()
            write_metadata_file(self.bag_path, self.metadata())

    def close(self):
        """
        Finalize the bag: MCAP summary (statistics, indexes) and metadata.yaml.

        Raises
        ------
        OSError
            If the data cannot be written; the file then stays a valid MCAP without summary
            holding everything up to the last successful flush.

        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._add_metadata_record()
                self._writer.finish()
                self._sink.commit()
                write_metadata_file(self.bag_path, self.metadata())
            finally:
                os.close(self._sink.fd)

    @property
    def closed(self):
        """Whether `close` was called."""
        return self._closed

    def metadata(self):
        """Return the BagMetadata dict of everything written so far."""
        return bag_metadata(self.file_name, list(self._topics.values()), self._start_ns,
                            self._end_ns)

    def _add_metadata_record(self):
        serialized = dump_yaml(self.metadata())
        self._writer.add_metadata('rosbag2', {'serialized_metadata': serialized})
        self._dirty = False

    def _check_open(self):
        if self._closed:
            raise OSError(errno.EBADF, f'recording {self.mcap_path} is closed')

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- reading, rebuilding, repairing --------------------------------------------------------

class BagError(ValueError):
    """A path that is not a readable bag (directory with an MCAP file, or an MCAP file)."""


def resolve_bag(path):
    """
    Return (bag directory, MCAP file) of a bag directory or of an MCAP file.

    Raises
    ------
    BagError
        With a one-line message if `path` does not exist or holds no MCAP file.

    """
    if not os.path.exists(path):
        raise BagError(f'no such bag: {path}')
    if os.path.isfile(path):
        if not _has_magic(path):
            raise BagError(f'not an MCAP file: {path}')
        return os.path.dirname(os.path.abspath(path)), path
    files = []
    meta = os.path.join(path, METADATA_FILE)
    if os.path.isfile(meta):
        try:
            with open(meta) as stream:
                info = yaml.safe_load(stream)['rosbag2_bagfile_information']
            files = [os.path.join(path, os.path.basename(f))
                     for f in info['relative_file_paths']]
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            files = []
    if not files:
        try:
            files = sorted(os.path.join(path, f) for f in os.listdir(path)
                           if f.endswith('.mcap'))
        except OSError as error:
            raise BagError(f'cannot read bag {path}: {error.strerror}') from None
    files = [f for f in files if os.path.isfile(f)]
    if not files:
        raise BagError(f'not a bag (no .mcap file): {path}')
    if not _has_magic(files[0]):
        raise BagError(f'not an MCAP file: {files[0]}')
    return path, files[0]


def _has_magic(path):
    try:
        with open(path, 'rb') as stream:
            return stream.read(len(_MAGIC)) == _MAGIC
    except OSError as error:
        raise BagError(f'cannot read {path}: {error.strerror}') from None


class McapContents:
    """
    Everything in one MCAP file, read in file order.

    Attributes
    ----------
    header : mcap.records.Header
    schemas, channels : dict
        By id.
    messages : list of mcap.records.Message
        In file order.
    metadata : list of mcap.records.Metadata
    complete : bool
        The file ends with a footer (it was closed); False after a crash.
    valid_bytes : int
        Length of the readable prefix of the file.

    """

    def __init__(self):
        self.header = None
        self.schemas, self.channels = {}, {}
        self.messages, self.metadata = [], []
        self.complete = False
        self.valid_bytes = 0

    def topics(self):
        """Return the per-topic dicts of `bag_metadata` (channel order) and start/end ns."""
        counts = {}
        start = end = None
        for m in self.messages:
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
            start = m.log_time if start is None else min(start, m.log_time)
            end = m.log_time if end is None else max(end, m.log_time)
        topics = []
        for cid, channel in sorted(self.channels.items()):
            schema = self.schemas.get(channel.schema_id)
            topics.append({
                'name': channel.topic,
                'type': schema.name if schema else '',
                'serialization_format': channel.message_encoding,
                'offered_qos_profiles': parse_qos_profiles(
                    channel.metadata.get('offered_qos_profiles', '')),
                'type_description_hash': channel.metadata.get('topic_type_hash', ''),
                'message_count': counts.get(cid, 0)})
        return topics, start, end


def _readable_prefix(data):
    """Return (length of the whole records prefix of MCAP bytes, ends with a footer)."""
    pos = len(_MAGIC)
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from('<BQ', data, pos)
        end = pos + 9 + length
        if end > len(data):
            break
        if opcode == Opcode.FOOTER:
            if data[end:end + len(_MAGIC)] == _MAGIC:
                return end + len(_MAGIC), True
            break
        pos = end
    return pos, False


def read_mcap(path):
    """
    Read an MCAP file with the ``mcap`` library, tolerating a missing summary or a torn end.

    The readable prefix (whole records only) is parsed with `mcap.stream_reader.StreamReader`,
    so a file cut by a crash yields every record before the cut.

    Returns
    -------
    McapContents

    Raises
    ------
    BagError
        If the file cannot be read or is not MCAP.

    """
    try:
        with open(path, 'rb') as stream:
            data = stream.read()
    except OSError as error:
        raise BagError(f'cannot read {path}: {error.strerror}') from None
    if not data.startswith(_MAGIC):
        raise BagError(f'not an MCAP file: {path}')
    out = McapContents()
    out.valid_bytes, out.complete = _readable_prefix(data)
    prefix = data[:out.valid_bytes]
    reader = StreamReader(io.BytesIO(prefix[len(_MAGIC):]), skip_magic=True)
    try:
        for record in reader.records:
            if isinstance(record, Header):
                out.header = record
            elif isinstance(record, Schema):
                out.schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                out.channels.setdefault(record.id, record)
            elif isinstance(record, Message):
                out.messages.append(record)
            elif isinstance(record, Metadata):
                out.metadata.append(record)
            elif isinstance(record, Footer):
                break
    except EndOfFile:
        pass
    except Exception as error:  # noqa: B902 - a damaged record ends the readable part
        raise BagError(f'damaged MCAP file {path}: {error}') from None
    return out


def rebuild_metadata(bag, write=True):
    """
    Rebuild ``metadata.yaml`` of a bag from its MCAP file alone (e.g. after a crash).

    Parameters
    ----------
    bag : str
        Bag directory or MCAP file.
    write : bool
        Write ``metadata.yaml`` into the bag directory.

    Returns
    -------
    dict
        The BagMetadata.

    """
    bag_path, mcap_path, _, metadata = _read_bag(bag)
    if write:
        write_metadata_file(bag_path, metadata)
    return metadata


def _read_bag(bag):
    """Return the bag directory, MCAP path, McapContents and BagMetadata of a bag."""
    bag_path, mcap_path = resolve_bag(bag)
    contents = read_mcap(mcap_path)
    topics, start, end = contents.topics()
    return bag_path, mcap_path, contents, bag_metadata(os.path.basename(mcap_path), topics,
                                                       start, end)


def repair_bag(bag):
    """
    Make a crashed bag whole: rewrite its MCAP file with a summary, and metadata.yaml.

    A file that already has its summary is left as it is (only metadata.yaml is rewritten).
    The rewritten file holds the same schemas, channels and messages, in the same order,
    with chunk and message indexes, statistics and a final ``rosbag2`` metadata record; it
    replaces the original atomically.

    Returns
    -------
    dict
        The BagMetadata.

    """
    bag_path, mcap_path, contents, metadata = _read_bag(bag)
    if not contents.complete:
        tmp = mcap_path + '.repair'
        try:
            with open(tmp, 'wb') as stream:
                writer = Writer(stream, compression=CompressionType.NONE,
                                index_types=IndexType.ALL)
                profile = contents.header.profile if contents.header else PROFILE
                writer.start(profile=profile, library=LIBRARY)
                schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data)
                              for sid, s in sorted(contents.schemas.items())}
                channel_ids = {cid: writer.register_channel(
                    c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                    dict(c.metadata)) for cid, c in sorted(contents.channels.items())}
                for m in contents.messages:
                    writer.add_message(channel_ids[m.channel_id], m.log_time, m.data,
                                       m.publish_time, m.sequence)
                writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(metadata)})
                writer.finish()
                stream.flush()
                os.fsync(stream.fileno())
            os.replace(tmp, mcap_path)
        except OSError as error:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise OSError(error.errno, f'cannot repair {mcap_path}: {error.strerror}') \
                from error
    write_metadata_file(bag_path, metadata)
    return metadata
