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
import os
import threading

from mcap.writer import IndexType, Writer

from .bag_format import bag_metadata, COMPRESSION, dump_yaml, fsync_directory, LIBRARY
from .bag_format import message_definition, PROFILE, qos_profiles_yaml, qos_to_dict
from .bag_format import SERIALIZATION_FORMAT, type_description_hash, type_name
from .bag_format import write_metadata_file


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
        if compression not in COMPRESSION:
            raise ValueError(f'compression must be one of {sorted(COMPRESSION)}, '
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
                              compression=COMPRESSION[compression], index_types=IndexType.ALL,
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
            fsync_directory(self.bag_path)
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
