"""
The rosbag2 (Jazzy) bag format of the recordings: type names, schemas, QoS and metadata.

Follows rosbag2_storage_mcap ``mcap_storage.cpp``, rosbag2_storage ``yaml.hpp`` / ``qos.cpp``
and rosbag2_cpp ``local_message_definition_source.cpp``; `recorder` writes with it and
`bag_reader` reads, rebuilds and repairs with it. See ``doc/recording.md``.
"""

import json
import os
import re
import struct
import sys
import zlib

from mcap.writer import CompressionType, LIBRARY_IDENTIFIER
import yaml

from ..core.planning.config import NODE_NAME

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

#: MCAP Metadata record of the parameters a node ran with: one key, a parameters file text
PARAMETERS_RECORD = 'cable_balance_planner.parameters'
PARAMETERS_KEY = 'yaml'
#: MCAP Metadata record of rosbag2's BagMetadata (one, written when the bag is closed)
ROSBAG2_RECORD = 'rosbag2'

COMPRESSION = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
               'lz4': CompressionType.LZ4}
MCAP_MAGIC = b'\x89MCAP0\r\n'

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


_PLAIN_KEY = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')


def dump_block_yaml(data):
    """
    Return `data` (dicts, lists, str, int, bool, None) as block YAML, fast.

    The same document as `dump_yaml` for a YAML reader, in a fraction of its time (strings
    are written JSON-quoted): ``metadata.yaml`` is rewritten with it while the node runs.
    """
    return '\n'.join(_block(data, 0)) + '\n'


def _scalar(value):
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return yaml.safe_dump(value).splitlines()[0]
    if isinstance(value, str):
        return json.dumps(value)
    if value == {} or value == []:
        return '{}' if isinstance(value, dict) else '[]'
    raise TypeError(f'cannot write {type(value).__name__} as a YAML scalar')


def _is_scalar(value):
    return not isinstance(value, (dict, list, tuple)) or len(value) == 0


def _block(value, indent):
    pad, lines = ' ' * indent, []
    if isinstance(value, dict):
        for key, item in value.items():
            key = key if _PLAIN_KEY.match(str(key)) else json.dumps(str(key))
            if _is_scalar(item):
                lines.append(f'{pad}{key}: {_scalar(item)}')
            else:
                lines.append(f'{pad}{key}:')
                lines.extend(_block(item, indent + 2))
    elif isinstance(value, (list, tuple)):
        for item in value:
            if _is_scalar(item):
                lines.append(f'{pad}- {_scalar(item)}')
            else:
                inner = _block(item, indent + 2)
                inner[0] = f'{pad}- {inner[0][indent + 2:]}'
                lines.extend(inner)
    else:
        lines.append(pad + _scalar(value))
    return lines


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
    text = dump_block_yaml({'rosbag2_bagfile_information': metadata})
    try:
        with open(tmp, 'w') as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
        fsync_directory(bag_path)
    except OSError as error:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise OSError(error.errno, f'cannot write {path}: {error.strerror}') from error


def fsync_directory(path):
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


# --- parameters record ---------------------------------------------------------------------

def parameters_yaml(values, node_name=NODE_NAME):
    r"""
    Return a ROS 2 parameters file text holding flat parameter values, nested by their dots.

    Parameters
    ----------
    values : dict
        Flat name -> plain value (``robot.mass`` -> 3.0), e.g. every parameter of a node.
    node_name : str
        The node of the file's one section.

    Returns
    -------
    str
        ``node_name:\n  ros__parameters:\n    robot:\n      mass: 3.0 ...``, in the order
        of `values`; infinities as ``.inf``; readable by
        ``core.planning.config.load_config`` and by ``--params-file``.

    """
    nested = {}
    for name, value in values.items():
        *groups, key = name.split('.')
        level = nested
        for group in groups:
            level = level.setdefault(group, {})
        level[key] = list(value) if isinstance(value, (list, tuple)) else value
    return yaml.safe_dump({node_name: {'ros__parameters': nested}}, sort_keys=False,
                          default_flow_style=False, width=1 << 16)


# --- MCAP summary fix-up -------------------------------------------------------------------

_FOOTER = struct.Struct('<BQQQI')         # opcode, length, summary_start, offset_start, crc
_SUMMARY_OFFSET = struct.Struct('<BQBQQ')  # opcode, length, group opcode, start, length
_OPCODE_FOOTER, _OPCODE_SUMMARY_OFFSET = 0x02, 0x0E


def drop_empty_summary_groups(tail, tail_start):
    """
    Remove the SummaryOffset records of empty groups from the end of a finished MCAP file.

    The ``mcap`` writer writes a SummaryOffset for every index kind it was asked for, also
    when the group is empty (an AttachmentIndex group in a file without attachments, a
    ChunkIndex group in a file without messages); the MCAP specification wants a
    SummaryOffset to point at a group, and ``pymcap-cli doctor`` reports an error. The
    footer's summary CRC is recomputed.

    Parameters
    ----------
    tail : bytes
        The file from at least the summary start to its end (footer and magic included).
    tail_start : int
        The file offset of ``tail[0]``.

    Returns
    -------
    bytes
        The new tail (the same object if nothing changed).

    """
    footer_at = len(tail) - len(MCAP_MAGIC) - _FOOTER.size
    if footer_at < 0 or tail[len(tail) - len(MCAP_MAGIC):] != MCAP_MAGIC:
        raise ValueError('not the end of an MCAP file')
    opcode, _, summary_start, offset_start, crc = _FOOTER.unpack_from(tail, footer_at)
    if opcode != _OPCODE_FOOTER:
        raise ValueError('no MCAP footer at the end of the file')
    if summary_start == 0 or offset_start == 0:
        return tail
    if summary_start < tail_start:
        raise ValueError('the tail does not hold the whole summary')
    first = offset_start - tail_start
    kept, dropped = bytearray(), 0
    for at in range(first, footer_at, _SUMMARY_OFFSET.size):
        record = tail[at:at + _SUMMARY_OFFSET.size]
        fields = _SUMMARY_OFFSET.unpack(record)
        if fields[0] != _OPCODE_SUMMARY_OFFSET:
            raise ValueError('unexpected record among the summary offsets')
        if fields[4] == 0:
            dropped += 1
        else:
            kept += record
    if not dropped:
        return tail
    if not kept:
        offset_start = 0
    summary = bytes(tail[summary_start - tail_start:first]) + bytes(kept)
    if crc:
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack('<BQQQ', _OPCODE_FOOTER, 20, summary_start,
                                     offset_start), crc)
    return (bytes(tail[:first]) + bytes(kept)
            + _FOOTER.pack(_OPCODE_FOOTER, 20, summary_start, offset_start, crc) + MCAP_MAGIC)


def fix_summary_file(path):
    """Apply `drop_empty_summary_groups` to a finished MCAP file in place (not fsynced)."""
    with open(path, 'r+b') as stream:
        stream.seek(0, os.SEEK_END)
        size = stream.tell()
        stream.seek(max(0, size - len(MCAP_MAGIC) - _FOOTER.size))
        end = stream.read()
        summary_start = _FOOTER.unpack_from(end, 0)[2] if len(end) >= _FOOTER.size else 0
        if summary_start == 0:
            return
        stream.seek(summary_start)
        tail = stream.read()
        fixed = drop_empty_summary_groups(tail, summary_start)
        if fixed is not tail:
            stream.seek(summary_start)
            stream.write(fixed)
            stream.truncate()
