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
- a Metadata record named ``rosbag2`` whose ``serialized_metadata`` is the BagMetadata YAML,
  written once, when the bag is closed (or repaired);
- Metadata records written by the user of the recorder (`BagRecorder.add_metadata`), e.g. the
  node's parameters (``cable_balance_planner.parameters``, key ``yaml``).

The summary has no SummaryOffset for an empty group (`bag_format.drop_empty_summary_groups`),
so ``pymcap-cli doctor`` finds no error in a closed bag.

Crash safety: nothing reaches the file between two `BagRecorder.flush` (or `sync`) calls
(the MCAP writer writes into memory); a flush closes the current chunk, appends the bytes and
fsyncs; `flush` also atomically rewrites ``metadata.yaml`` (`sync` leaves that to a later
`write_metadata`). A ``kill -9`` thus leaves a valid MCAP file without a summary that ends
at the last flush, plus a ``metadata.yaml`` that describes the file as of its last rewrite.
A failed write (ENOSPC, EACCES, ...) truncates the file back to the last flushed byte, keeps
the data in memory for the next flush and raises OSError, so flushed data is never
corrupted. The data kept in memory is bounded (``max_pending_bytes``): beyond it the
recording stops (`RecordingStopped`): the unsaved data is dropped and counted, later writes
are refused, and the file stays what the last good flush left (a bag without summary, read
as after a crash). `rebuild_metadata` and `repair_bag` (module ``bag_reader``) rebuild
``metadata.yaml`` (and, for the latter, the MCAP summary) from the file alone.
"""

import datetime
import errno
import os
import threading

from mcap.writer import IndexType, Writer

from .bag_format import bag_metadata, COMPRESSION, drop_empty_summary_groups, dump_yaml
from .bag_format import fsync_directory, LIBRARY, message_definition, PROFILE
from .bag_format import qos_profiles_yaml, qos_to_dict, ROSBAG2_RECORD, SERIALIZATION_FORMAT
from .bag_format import type_description_hash, type_name, write_metadata_file

#: Default bound of the unsaved bytes a recorder keeps while the disk refuses them.
MAX_PENDING_BYTES = 128 << 20


class RecordingStopped(OSError):
    """The recording gave up: too much data could not be saved (see `BagRecorder`)."""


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

    def discard(self):
        """Forget the pending bytes; return how many there were."""
        dropped = len(self.pending)
        self.pending = bytearray()
        return dropped

    def fix_summary(self):
        """Drop empty summary groups from the pending end of a finished file."""
        tail = bytes(self.pending)
        # the summary follows the last flush, so it is pending as a whole
        self.pending = bytearray(drop_empty_summary_groups(tail, self.committed))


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
    max_pending_bytes : int
        Unsaved bytes (the disk refused them) above which the recording stops with
        `RecordingStopped`.

    Attributes
    ----------
    lost_messages : int
        Messages dropped since the recording stopped.
    stopped : str or None
        Why the recording stopped, or None.

    Raises
    ------
    OSError
        If the directory or the files cannot be created, with the path and the reason.

    """

    def __init__(self, record_dir, node_name='cable_balance_planner', *, compression='none',
                 chunk_size=1 << 20, max_pending_bytes=MAX_PENDING_BYTES):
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
        self._saved = self._snapshot()      # counts and times as of the last good flush
        self._max_pending = int(max_pending_bytes)
        self.lost_messages = 0
        self.stopped = None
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
            if self.stopped:
                self.lost_messages += 1
                raise RecordingStopped(errno.EIO, f'recording {self.mcap_path} stopped '
                                                  f'({self.stopped}); message not recorded')
            info['sequence'] = (info['sequence'] + 1) & 0xFFFFFFFF
            self._writer.add_message(channel_id=info['channel_id'], log_time=time_ns,
                                     data=data, publish_time=time_ns,
                                     sequence=info['sequence'])
            info['message_count'] += 1
            self._start_ns = time_ns if self._start_ns is None else min(self._start_ns, time_ns)
            self._end_ns = time_ns if self._end_ns is None else max(self._end_ns, time_ns)

    def add_metadata(self, name, data):
        """
        Add an MCAP Metadata record (kept in memory until the next `flush`).

        Parameters
        ----------
        name : str
            Record name, e.g. ``bag_format.PARAMETERS_RECORD``.
        data : dict
            str -> str.

        """
        with self._lock:
            self._check_open()
            if self.stopped:
                raise RecordingStopped(errno.EIO, f'recording {self.mcap_path} stopped '
                                                  f'({self.stopped}); {name} not recorded')
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def flush(self):
        """
        Put everything written so far on disk: close the chunk, fsync, rewrite metadata.yaml.

        Raises
        ------
        OSError
            If the disk refuses the data (full, read-only, ...); the file keeps what earlier
            flushes saved and the data is retried at the next flush.
        RecordingStopped
            (an OSError) If the disk refused the data and more than ``max_pending_bytes``
            are unsaved: they are dropped and the recording stops.

        """
        with self._lock:
            self._sync()
            write_metadata_file(self.bag_path, self.metadata())

    def sync(self):
        """Put everything written so far into the MCAP file, as `flush`, not metadata.yaml."""
        with self._lock:
            self._sync()

    def write_metadata(self):
        """Rewrite ``metadata.yaml`` for what is in the MCAP file (atomically)."""
        with self._lock:
            self._check_open()
            write_metadata_file(self.bag_path, self.metadata())

    def _sync(self):
        self._check_open()
        if self.stopped:
            raise RecordingStopped(errno.EIO, f'recording {self.mcap_path} stopped '
                                              f'({self.stopped})')
        self._writer.flush()
        try:
            self._sink.commit()
        except OSError as error:
            if len(self._sink.pending) <= self._max_pending:
                raise
            self._stop(error)
        self._saved = self._snapshot()

    def _stop(self, error):
        """Drop the unsaved data and refuse more; raise RecordingStopped."""
        dropped = self._sink.discard()
        lost = sum(t['message_count'] for t in self._topics.values()) - \
            sum(self._saved[0].values())
        self.lost_messages += lost
        self.stopped = (f'{dropped} unsaved bytes ({lost} messages) dropped: more than '
                        f'{self._max_pending} bytes could not be written: '
                        f'{error.strerror or error}')
        raise RecordingStopped(error.errno or errno.EIO,
                               f'recording {self.mcap_path} stopped: {self.stopped}') \
            from error

    def _snapshot(self):
        return ({t: info['message_count'] for t, info in self._topics.items()},
                self._start_ns, self._end_ns)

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
                if self.stopped:
                    write_metadata_file(self.bag_path, self.metadata())
                    raise RecordingStopped(
                        errno.EIO, f'recording {self.mcap_path} was stopped ({self.stopped}; '
                        f'{self.lost_messages} messages lost in all): the file ends at its '
                        'last good flush, without summary')
                self._writer.add_metadata(ROSBAG2_RECORD, {
                    'serialized_metadata': dump_yaml(self.metadata())})
                self._writer.finish()
                self._sink.fix_summary()
                self._sink.commit()
                write_metadata_file(self.bag_path, self.metadata())
            finally:
                os.close(self._sink.fd)

    @property
    def closed(self):
        """Whether `close` was called."""
        return self._closed

    def metadata(self):
        """Return the BagMetadata dict of everything written so far (saved, once stopped)."""
        if not self.stopped:
            return bag_metadata(self.file_name, list(self._topics.values()), self._start_ns,
                                self._end_ns)
        counts, start, end = self._saved
        topics = [{**info, 'message_count': counts.get(name, 0)}
                  for name, info in self._topics.items()]
        return bag_metadata(self.file_name, topics, start, end)

    def _check_open(self):
        if self._closed:
            raise OSError(errno.EBADF, f'recording {self.mcap_path} is closed')

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
