"""
BagRecorder: bags read back by two independent readers, crash safety, disk errors.

The readers are the ``mcap`` library with ``mcap-ros2-support``'s decoder, and ``rosbags``
(its rosbag2 reader and its ROS 2 Jazzy type store); neither is this project's code. The
expected schema texts are rebuilt here from the installed ``.msg`` files by a separate walk.
"""

import array
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time

from bag_samples import declare_topics, goal_pose, GOALS, INPUTS, LATCHED, NS, OUTPUTS
from bag_samples import record_plan, sample_plans, write_recording
from cable_balance_planner.ros import bag_format, bag_reader
from cable_balance_planner.ros import recorder as rec
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader, NonSeekingReader
from mcap_ros2.decoder import DecoderFactory
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores
import yaml


@pytest.fixture(scope='module')
def plans():
    return sample_plans()


@pytest.fixture(scope='module')
def recording(tmp_path_factory, plans):
    return write_recording(tmp_path_factory.mktemp('rec'), plans)


# --- an independent view of the expected content -------------------------------------------

def plain(value):
    """Return `value` (rclpy message or any reader's decoded object) as plain Python data."""
    if hasattr(value, 'get_fields_and_field_types'):
        return {name: plain(getattr(value, name))
                for name in value.get_fields_and_field_types()}
    if isinstance(value, (bytes, bytearray)) and len(value) == 1:
        return value[0]
    if isinstance(value, (list, tuple, array.array)) or type(value).__name__ == 'ndarray':
        return [plain(v) for v in value]
    if hasattr(value, 'item') and not isinstance(value, (str, bytes)):
        return value.item()
    return value


def received(msg):
    """Return `msg` as a subscriber receives it (float32 fields rounded): the reference."""
    return deserialize_message(serialize_message(msg), type(msg))


def same(original, decoded):
    """Compare an rclpy message, as received, with a decoded object field by field."""
    expected = plain(received(original))

    def walk(exp, obj, path):
        if isinstance(exp, dict):
            for name, sub in exp.items():
                assert hasattr(obj, name), f'{path}.{name} missing'
                walk(sub, getattr(obj, name), f'{path}.{name}')
        elif isinstance(exp, list):
            items = list(obj)
            assert len(items) == len(exp), f'{path}: {len(items)} != {len(exp)} items'
            for i, (e, o) in enumerate(zip(exp, items)):
                walk(e, o, f'{path}[{i}]')
        else:
            assert plain(obj) == exp, f'{path}: {plain(obj)!r} != {exp!r}'

    walk(expected, decoded, type(original).__name__)


def installed_msg(name):
    """Read the installed .msg file of pkg/Type."""
    package, short = name.split('/')[0], name.split('/')[-1]
    with open(os.path.join(sys.prefix, 'share', package, 'msg', short + '.msg')) as stream:
        return stream.read()


DEPENDENCIES = {
    'diagnostic_msgs/msg/DiagnosticArray': {
        'diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue', 'std_msgs/Header',
        'builtin_interfaces/Time'},
    'geometry_msgs/msg/PoseStamped': {
        'std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Pose',
        'geometry_msgs/Point', 'geometry_msgs/Quaternion'},
    'std_msgs/msg/Float64MultiArray': {
        'std_msgs/MultiArrayLayout', 'std_msgs/MultiArrayDimension'},
}


# --- the MCAP file ---------------------------------------------------------------------------

def test_bag_layout(recording):
    recorder, _ = recording
    name = os.path.basename(recorder.bag_path)
    assert re.fullmatch(r'cable_balance_planner_\d{8}-\d{6}(_\d+)?', name)
    assert sorted(os.listdir(recorder.bag_path)) == sorted([f'{name}_0.mcap',
                                                            'metadata.yaml'])


def test_summary_statistics_and_indexes(recording):
    recorder, written = recording
    with open(recorder.mcap_path, 'rb') as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
    assert header.profile == 'ros2'
    stats = summary.statistics
    assert stats.message_count == len(written)
    assert stats.message_start_time == min(t for _, _, t in written)
    assert stats.message_end_time == max(t for _, _, t in written)
    assert stats.channel_count == len(INPUTS) + len(OUTPUTS) == len(summary.channels)
    assert stats.schema_count == len(set(INPUTS.values()) | set(OUTPUTS.values()))
    assert summary.chunk_indexes and stats.chunk_count == len(summary.chunk_indexes)
    for index in summary.chunk_indexes:
        assert index.compression == ''
        assert index.message_index_length > 0 and index.message_index_offsets
    for channel in summary.channels.values():
        assert channel.schema_id in summary.schemas
        assert channel.message_encoding == 'cdr'
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == 'ros2msg'
        assert re.fullmatch(r'[a-z_]+/msg/[A-Za-z0-9]+', schema.name)
        qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert isinstance(qos, list) and len(qos) == 1
        latched = channel.topic in OUTPUTS
        assert qos[0]['durability'] == ('transient_local' if latched else 'volatile')
        assert qos[0]['reliability'] == 'reliable' and qos[0]['history'] == 'keep_last'
        assert qos[0]['depth'] == (1 if latched else 10)
        package, _, short = schema.name.split('/')
        with open(os.path.join(sys.prefix, 'share', package, 'msg', short + '.json')) as s:
            hashes = yaml.safe_load(s)['type_hashes']
        assert channel.metadata['topic_type_hash'] == hashes[0]['hash_string']
        assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    # one rosbag2 metadata record, written at close: it describes the whole bag
    rosbag2 = [m for m in metadata if m.name == 'rosbag2']
    assert len(rosbag2) == 1 and len(summary.metadata_indexes) == len(metadata)
    final = yaml.safe_load(rosbag2[-1].metadata['serialized_metadata'])
    assert final['version'] == 9 and final['storage_identifier'] == 'mcap'
    assert final['message_count'] == len(written)


def test_pymcap_cli_doctor_passes(recording):
    recorder, _ = recording
    doctor = shutil.which('pymcap-cli', path=os.path.dirname(sys.executable)) or \
        shutil.which('pymcap-cli')
    if doctor is None:
        pytest.skip('pymcap-cli is not installed (extra "test")')
    proc = subprocess.run([doctor, 'doctor', recorder.mcap_path], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'passed MCAP doctor checks' in proc.stdout


@pytest.mark.parametrize('type_name', sorted(DEPENDENCIES))
def test_schema_text_is_rosbag2_full_text(recording, type_name):
    recorder, _ = recording
    with open(recorder.mcap_path, 'rb') as stream:
        schemas = make_reader(stream).get_summary().schemas.values()
    text = next(s for s in schemas if s.name == type_name).data.decode()
    separator = '\n' + '=' * 80 + '\n'
    blocks = text.split(separator)
    assert blocks[0] == installed_msg(type_name)
    names = []
    for block in blocks[1:]:
        first, _, body = block.partition('\n')
        assert first.startswith('MSG: ')
        names.append(first[5:])
        assert body == installed_msg(first[5:])
    assert len(names) == len(set(names)) and set(names) == DEPENDENCIES[type_name]


def test_mcap_ros2_decoder_reads_every_message(recording):
    recorder, written = recording
    with open(recorder.mcap_path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(log_time_order=False))
    assert len(decoded) == len(written)
    for (topic, msg, t), (schema, channel, message, obj) in zip(written, decoded):
        assert channel.topic == topic
        assert message.log_time == message.publish_time == t
        # rclpy's CDR leaves alignment padding uninitialized, so bytes are compared in
        # test_recorded_bytes_are_the_serialized_bytes; here the content
        assert deserialize_message(message.data, type(msg)) == received(msg)
        same(msg, obj)


def test_recorded_bytes_are_the_serialized_bytes(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    recorder = rec.BagRecorder(str(tmp_path))
    recorder.add_topic('/pose', PoseStamped, LATCHED)
    recorder.add_topic('/status', DiagnosticArray, LATCHED)
    pose = goal_pose(GOALS[0], 5)
    data = [serialize_message(pose), serialize_message(DiagnosticArray())]
    recorder.write('/pose', data[0], 5)
    recorder.write('/status', data[1], 6)
    recorder.write('/pose', pose, 7)
    recorder.close()
    with open(recorder.mcap_path, 'rb') as stream:
        got = [m.data for _, _, m in make_reader(stream).iter_messages()]
    assert got[:2] == data
    assert deserialize_message(got[2], PoseStamped) == pose


def test_rosbags_reader_reads_every_message(recording):
    recorder, written = recording
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(recorder.bag_path) as reader:
        assert reader.message_count == len(written)
        connections = {c.topic: c for c in reader.connections}
        assert set(connections) == set(INPUTS) | set(OUTPUTS)
        for topic, c in connections.items():
            msg_type = {**INPUTS, **OUTPUTS}[topic]
            assert c.msgtype == bag_format.type_name(msg_type)
            assert c.msgcount == sum(1 for w in written if w[0] == topic)
            qos = c.ext.offered_qos_profiles[0]
            assert qos.durability.name == ('TRANSIENT_LOCAL' if topic in OUTPUTS
                                           else 'VOLATILE')
            assert qos.depth == (1 if topic in OUTPUTS else 10)
        got = [(c.topic, t, typestore.deserialize_cdr(raw, c.msgtype))
               for c, t, raw in reader.messages()]
    assert len(got) == len(written)
    for (topic, msg, t), (topic_read, t_read, obj) in zip(written, got):
        assert (topic, t) == (topic_read, t_read)
        same(msg, obj)


def test_metadata_yaml_matches_the_mcap(recording):
    recorder, written = recording
    with open(os.path.join(recorder.bag_path, 'metadata.yaml')) as stream:
        info = yaml.safe_load(stream)['rosbag2_bagfile_information']
    times = [t for _, _, t in written]
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == [recorder.file_name]
    assert info['message_count'] == len(written)
    assert info['starting_time']['nanoseconds_since_epoch'] == min(times)
    assert info['duration']['nanoseconds'] == max(times) - min(times)
    assert info['files'] == [{'path': recorder.file_name,
                              'starting_time': info['starting_time'],
                              'duration': info['duration'], 'message_count': len(written)}]
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['ros_distro'] == 'jazzy'
    counts = {}
    for topic, _, _ in written:
        counts[topic] = counts.get(topic, 0) + 1
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        assert entry['message_count'] == counts.get(meta['name'], 0)
        assert meta['serialization_format'] == 'cdr'
        assert meta['type_description_hash'].startswith('RIHS01_')
        (qos,) = meta['offered_qos_profiles']
        assert set(qos) == {'history', 'depth', 'reliability', 'durability', 'deadline',
                            'lifespan', 'liveliness', 'liveliness_lease_duration',
                            'avoid_ros_namespace_conventions'}
        assert all(isinstance(qos[k], str) for k in ('history', 'reliability', 'durability',
                                                     'liveliness'))
        assert qos['deadline'] == {'sec': 0, 'nsec': 0}
    # the same metadata comes back from the MCAP file alone
    assert bag_reader.rebuild_metadata(recorder.bag_path, write=False) == info


# --- errors --------------------------------------------------------------------------------

def test_unwritable_record_dir_is_a_clear_oserror(tmp_path):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    with pytest.raises(OSError, match=r'cannot create record_dir .*a_file/rec: Not a direct'):
        rec.BagRecorder(str(blocker / 'rec'))


def test_read_only_record_dir_is_a_clear_oserror(tmp_path):
    if os.geteuid() != 0:
        tmp_path.chmod(0o500)
        record_dir, reason = tmp_path / 'rec', 'Permission denied'
    elif os.path.isdir('/sys/kernel'):
        record_dir, reason = '/sys/kernel/cbp_record', 'Operation not permitted'
    else:
        pytest.skip('root writes into read-only directories and there is no /sys')
    try:
        with pytest.raises(OSError) as info:
            rec.BagRecorder(str(record_dir))
        assert f'cannot create record_dir {record_dir}: {reason}' in str(info.value)
    finally:
        tmp_path.chmod(0o700)


def until_end_of_file(items):
    """Yield `items` until mcap's EndOfFile: a file without summary and footer ends so."""
    try:
        yield from items
    except EndOfFile:
        return


def count_messages(path):
    """Count the messages of an MCAP file with mcap's non-seeking reader (no summary)."""
    with open(path, 'rb') as stream:
        topics = [channel.topic for _, channel, _ in until_end_of_file(
            NonSeekingReader(stream).iter_messages(log_time_order=False))]
    return len(topics), topics


def test_disk_full_keeps_flushed_data_and_retries(tmp_path, plans):
    recorder = rec.BagRecorder(str(tmp_path))
    declare_topics(recorder)
    t = 1_700_000_000_000_000_000
    first = record_plan(recorder, NS + 'goal_pose', goal_pose(GOALS[0], t), plans[0], 1, t)
    size = os.path.getsize(recorder.mcap_path)
    good_fd = recorder._sink.fd
    full = os.open('/dev/full', os.O_WRONLY)
    recorder._sink.fd = full             # every write now fails with ENOSPC, as on a full disk
    second = record_plan(recorder, NS + 'goal_pose', goal_pose(GOALS[1], t + 10**9),
                         plans[1], 2, t + 10**9, flush=False)
    with pytest.raises(OSError, match=r'cannot write recording .*No space left on device'):
        recorder.flush()
    recorder._sink.fd = good_fd
    os.close(full)
    assert os.path.getsize(recorder.mcap_path) == size
    assert count_messages(recorder.mcap_path)[0] == len(first)
    with open(os.path.join(recorder.bag_path, 'metadata.yaml')) as stream:
        assert yaml.safe_load(stream)['rosbag2_bagfile_information']['message_count'] == \
            len(first)
    recorder.flush()                     # space is back: the kept data goes out
    recorder.close()
    with Reader(recorder.bag_path) as reader:
        assert reader.message_count == len(first) + len(second)
        assert len(list(reader.messages())) == len(first) + len(second)


def test_misuse_is_reported(tmp_path):
    from std_msgs.msg import Float64MultiArray, String
    recorder = rec.BagRecorder(str(tmp_path))
    recorder.add_topic('/x', String, LATCHED)
    recorder.add_topic('/x', String, LATCHED)     # the same declaration again is fine
    with pytest.raises(ValueError, match='already recorded with type std_msgs/msg/String'):
        recorder.add_topic('/x', Float64MultiArray, LATCHED)
    with pytest.raises(ValueError, match="'/y' was not declared"):
        recorder.write('/y', String(), 1)
    recorder.close()
    recorder.close()
    with pytest.raises(OSError, match='is closed'):
        recorder.write('/x', String(data='late'), 2)


def test_two_recorders_get_two_bags(tmp_path):
    a, b = rec.BagRecorder(str(tmp_path)), rec.BagRecorder(str(tmp_path))
    assert a.bag_path != b.bag_path
    a.close()
    b.close()
    with Reader(a.bag_path) as reader:
        assert reader.message_count == 0


# --- crash safety --------------------------------------------------------------------------

CRASHING_NODE = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, sys.argv[2])
    from bag_samples import declare_topics, goal_pose, NS, record_plan
    from cable_balance_planner.core.planning.pipeline import plan
    from cable_balance_planner.ros.recorder import BagRecorder
    recorder = BagRecorder(sys.argv[1])
    declare_topics(recorder)
    starts = [[0.5, -0.3, 1.1], [0.2, 0.3, 0.9], [0.6, 0.1, 1.0]]
    goals = [[0.2, 0.3, 0.9], [0.6, 0.1, 1.0], [0.5, -0.3, 1.1]]
    counts = []
    for k in range(3):
        t = time.time_ns()
        result = plan(starts[k], goals[k], 1.0)
        written = record_plan(recorder, NS + 'goal_pose', goal_pose(goals[k], t), result,
                              k + 1, t, flush=k < 2)
        counts.append(len(written))
    print(recorder.bag_path, counts[0] + counts[1], flush=True)
    time.sleep(60)    # killed here, the third plan written but not flushed
""")


def test_sigkill_after_two_plans_loses_neither(tmp_path):
    here = os.path.dirname(os.path.abspath(__file__))
    proc = subprocess.Popen([sys.executable, '-c', CRASHING_NODE, str(tmp_path), here],
                            stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(here))
    try:
        line = proc.stdout.readline()
        assert line, 'the recording process died'
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    bag, flushed = line.split()
    flushed = int(flushed)
    (mcap_file,) = [f for f in os.listdir(bag) if f.endswith('.mcap')]
    path = os.path.join(bag, mcap_file)
    # no summary, but every flushed message is there for mcap's non-seeking reader
    n, topics = count_messages(path)
    assert n == flushed and topics.count(NS + 'plan_status') == 2
    with open(path, 'rb') as stream:
        decoded = list(until_end_of_file(
            NonSeekingReader(stream, decoder_factories=[DecoderFactory()])
            .iter_decoded_messages(topics=[NS + 'counterweights'], log_time_order=False)))
    assert len(decoded) == 2 and all(len(d[3].data) == 3 for d in decoded)
    # metadata.yaml was written at the last flush, and can be rebuilt from the file alone
    with open(os.path.join(bag, 'metadata.yaml')) as stream:
        info = yaml.safe_load(stream)['rosbag2_bagfile_information']
    assert info['message_count'] == flushed
    assert bag_reader.rebuild_metadata(bag, write=False) == info
    # repaired, it opens in rosbags (which needs the summary) with both plans
    bag_reader.repair_bag(bag)
    with Reader(bag) as reader:
        assert reader.message_count == flushed
        statuses = [c for c, _, _ in reader.messages() if c.topic == NS + 'plan_status']
        assert len(statuses) == 2
    with open(path, 'rb') as stream:
        assert make_reader(stream).get_summary().statistics.message_count == flushed


def test_flush_is_prompt(tmp_path, plans):
    recorder = rec.BagRecorder(str(tmp_path))
    declare_topics(recorder)
    t0 = time.perf_counter()
    for k in range(10):
        record_plan(recorder, NS + 'goal_pose', goal_pose(GOALS[0], k), plans[0], k, k)
    assert (time.perf_counter() - t0) / 10 < 0.25
    recorder.close()
