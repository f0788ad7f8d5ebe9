"""
Read recordings back, also after a crash: `read_mcap`, `rebuild_metadata`, `repair_bag`.

A file cut by a ``kill -9`` is a valid MCAP file without summary that ends at the last
flush; `read_mcap` parses its readable prefix, `rebuild_metadata` rewrites
``metadata.yaml`` from it alone and `repair_bag` rewrites the file with its summary.
"""

import io
import os
import struct

from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer
import yaml

from .bag_format import bag_metadata, dump_yaml, fix_summary_file, LIBRARY, MCAP_MAGIC
from .bag_format import METADATA_FILE, parse_qos_profiles, PROFILE, ROSBAG2_RECORD
from .bag_format import write_metadata_file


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
            return stream.read(len(MCAP_MAGIC)) == MCAP_MAGIC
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
    metadata_positions : list of int
        For each metadata record, the number of messages before it in the file.
    complete : bool
        The file ends with a footer (it was closed); False after a crash.
    valid_bytes : int
        Length of the readable prefix of the file.

    """

    def __init__(self):
        self.header = None
        self.schemas, self.channels = {}, {}
        self.messages, self.metadata = [], []
        self.metadata_positions = []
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
    pos = len(MCAP_MAGIC)
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from('<BQ', data, pos)
        end = pos + 9 + length
        if end > len(data):
            break
        if opcode == Opcode.FOOTER:
            if data[end:end + len(MCAP_MAGIC)] == MCAP_MAGIC:
                return end + len(MCAP_MAGIC), True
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
    if not data.startswith(MCAP_MAGIC):
        raise BagError(f'not an MCAP file: {path}')
    out = McapContents()
    out.valid_bytes, out.complete = _readable_prefix(data)
    prefix = data[:out.valid_bytes]
    reader = StreamReader(io.BytesIO(prefix[len(MCAP_MAGIC):]), skip_magic=True)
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
                out.metadata_positions.append(len(out.messages))
            elif isinstance(record, Footer):
                break
    except EndOfFile:
        pass
    except Exception as error:  # noqa: B902 - a damaged record ends the readable part
        raise BagError(f'damaged MCAP file {path}: {error}') from None
    return out


def check_own_folder(path):
    """
    Refuse to write next to an MCAP file that is not in a bag directory of its own.

    A bag directory holds ``metadata.yaml`` or is named after its MCAP file
    (``name/name_0.mcap``, as rosbag2 writes it); `rebuild_metadata` and `repair_bag`
    write into it. A bare MCAP file elsewhere (``/tmp/x.mcap``) has no such folder.

    Raises
    ------
    BagError
        Naming the file; nothing is written.

    """
    resolve_bag(path)           # a bag or an MCAP file at all, first
    if not os.path.isfile(path):
        return
    folder = os.path.dirname(os.path.abspath(path))
    stem = os.path.splitext(os.path.basename(path))[0]
    if not (os.path.isfile(os.path.join(folder, METADATA_FILE))
            or stem.rsplit('_', 1)[0] == os.path.basename(folder)):
        raise BagError(f'{path} is an MCAP file outside a bag directory (no {METADATA_FILE} '
                       'beside it, its folder not named after it): give its bag directory; '
                       'nothing written')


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
    if write:
        check_own_folder(bag)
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
    check_own_folder(bag)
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
                for record in contents.metadata:    # the node's parameters records
                    if record.name != ROSBAG2_RECORD:
                        writer.add_metadata(record.name, dict(record.metadata))
                for m in contents.messages:
                    writer.add_message(channel_ids[m.channel_id], m.log_time, m.data,
                                       m.publish_time, m.sequence)
                writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(metadata)})
                writer.finish()
                stream.flush()
            fix_summary_file(tmp)
            with open(tmp, 'rb') as stream:
                os.fsync(stream.fileno())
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
