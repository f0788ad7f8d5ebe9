"""
The node's pure helpers, without a ROS graph.

Request limits, escaping, the parameters record, the MCAP summary fix-up and the bounded
recorder on a failing disk.
"""

import os
import re
import struct

from bag_samples import declare_topics, goal_pose, GOALS, NS, record_plan
from cable_balance_planner.core.planning.config import ALL_PARAMETERS, load_config
from cable_balance_planner.ros import bag_format
from cable_balance_planner.ros import recorder as rec
from cable_balance_planner.ros.messages import escape
from cable_balance_planner.ros.requests import check_limits, parse_task, Task
from mcap.reader import make_reader
from mcap.writer import IndexType, Writer
from planner_client import goal_pose as goal_pose_msg, plan_request
import pytest

PARAMS = {'frame_id': 'world', 'final_time': 1.0, 'sample_rate': 100.0,
          'max_final_time': 60.0, 'max_samples': 100000, 'max_moves': 100}


@pytest.mark.parametrize('text, escaped', [
    ('world', 'world'),
    ('a\nb', 'a\\nb'),
    ('a\r\tb', 'a\\r\\tb'),
    ('\x1b[31mred', '\\x1b[31mred'),
    ('\x00\x7f\x85', '\\x00\\x7f\\x85'),
    ('line\u2028sep', 'line\\u2028sep'),
    ('pulley_é', 'pulley_é'),
])
def test_escape_keeps_one_line(text, escaped):
    assert escape(text) == escaped


def test_parse_task_of_both_request_kinds():
    task = parse_task('plan_request', plan_request((0.5, -0.3, 1.1), (0.1, 0.2, 0.5), 2.5),
                      PARAMS)
    assert [list(p) for p in task.waypoints] == [[0.5, -0.3, 1.1], [0.1, 0.2, 0.5]]
    assert task.times == (0.0, 2.5) and task.duration == 2.5
    task = parse_task('goal_pose', goal_pose_msg((0.1, 0.2, 0.5)), PARAMS)
    assert task.waypoints[0] is None and task.times == (0.0, 1.0)


@pytest.mark.parametrize('tf, rate, match', [
    (60.000001, 100.0, 'final time 60.000001 s exceeds max_final_time 60 s (parameter '
                       'max_final_time)'),
    (1e308, 100.0, 'final time 1e+308 s exceeds max_final_time 60 s'),
    (50.0, 2001.0, '100051 trajectory points (final time 50 s x sample_rate 2001 Hz) exceed '
                   'max_samples 100000 (parameter max_samples)'),
])
def test_limits_refuse_before_any_work(tf, rate, match):
    with pytest.raises(ValueError, match=re.escape(match)):
        check_limits(Task((None, None), (0.0, tf)), {**PARAMS, 'sample_rate': rate})


def test_limits_admit_the_largest_task():
    check_limits(Task((None, None), (0.0, 60.0)), PARAMS)
    check_limits(Task((None, None), (0.0, 49.9995)), {**PARAMS, 'sample_rate': 2000.0})


def test_parameters_record_reads_back_with_load_config(tmp_path):
    values = {name: default for name, (default, _) in ALL_PARAMETERS.items()}
    values.update({'robot.mass': 4.5, 'robot.max_tension': float('inf'),
                   'robot.anchors': [-1.0, -1.0, 1.5, 1.0, -1.0, 1.5, 1.0, 1.0, 1.5,
                                     -1.0, 1.0, 1.5],
                   'solver.time_budget': 3.0, 'queue_size': 50, 'max_samples': 5000})
    text = bag_format.parameters_yaml(values)
    assert text.startswith('cable_balance_planner:\n  ros__parameters:\n    robot:\n')
    assert '      max_tension: .inf\n' in text
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    config = load_config(str(path))
    assert config.robot.n_cables == 4 and config.robot.mass == 4.5
    assert config.options.time_budget == 3.0
    assert config.params['queue_size'] == 50 and config.params['max_samples'] == 5000


def summary_offsets(path):
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
        stream.seek(-8 - 29, os.SEEK_END)
        footer = stream.read(29)
    return summary, struct.unpack('<BQQQI', footer)


@pytest.mark.parametrize('messages', [0, 3])
def test_empty_summary_groups_are_dropped(tmp_path, messages):
    path = str(tmp_path / 'x.mcap')
    with open(path, 'wb') as stream:
        writer = Writer(stream, index_types=IndexType.ALL, use_summary_offsets=True)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
        channel = writer.register_channel('/x', 'cdr', schema)
        for k in range(messages):
            writer.add_message(channel, k, b'\x00\x01\x00\x00\x01\x00\x00\x00\x00', k)
        writer.add_metadata('m', {'k': 'v'})
        writer.finish()
    bag_format.fix_summary_file(path)
    summary, footer = summary_offsets(path)       # the reader checks the summary CRC
    with open(path, 'rb') as stream:
        data = stream.read()
    offsets = data[footer[3]:len(data) - 8 - 29]
    groups = [struct.unpack_from('<BQBQQ', offsets, at) for at in range(0, len(offsets), 26)]
    assert groups and all(g[0] == 0x0E and g[4] > 0 for g in groups)
    # schemas, channels, statistics, metadata index; chunk index only with messages; never
    # the (empty) attachment index
    expected = {0x03, 0x04, 0x0B, 0x0D} | ({0x08} if messages else set())
    assert {g[2] for g in groups} == expected
    assert summary.statistics.message_count == messages
    with open(path, 'rb') as stream:
        assert len(list(make_reader(stream).iter_messages())) == messages


def test_failing_disk_bounds_pending_bytes_and_stops_recording(tmp_path):
    from cable_balance_planner.core.planning.pipeline import plan
    result = plan([0.5, -0.3, 1.1], GOALS[0], 1.0)
    recorder = rec.BagRecorder(str(tmp_path), max_pending_bytes=200_000)
    declare_topics(recorder)
    t = 1_700_000_000_000_000_000
    first = record_plan(recorder, NS + 'goal_pose', goal_pose(GOALS[0], t), result, 1, t)
    size = os.path.getsize(recorder.mcap_path)
    good_fd = recorder._sink.fd
    full = os.open('/dev/full', os.O_WRONLY)
    recorder._sink.fd = full             # every write now fails with ENOSPC
    errors = []
    for k in range(2, 40):
        try:
            record_plan(recorder, NS + 'goal_pose', goal_pose(GOALS[0], t + k), result, k,
                        t + k)
        except OSError as error:
            errors.append(error)
            if isinstance(error, rec.RecordingStopped):
                break
        assert len(recorder._sink.pending) <= 200_000 + 150_000     # one plan above
    recorder._sink.fd = good_fd
    os.close(full)
    assert isinstance(errors[-1], rec.RecordingStopped)
    assert 'No space left on device' in str(errors[0])
    assert 'unsaved bytes' in str(errors[-1]) and recorder.stopped
    assert len(recorder._sink.pending) == 0
    with pytest.raises(rec.RecordingStopped):
        recorder.write(NS + 'goal_pose', goal_pose(GOALS[1], t + 99), t + 99)
    assert recorder.lost_messages > 0
    with pytest.raises(rec.RecordingStopped, match='was stopped'):
        recorder.close()
    # the file is what the last good flush left; metadata.yaml describes exactly that
    assert os.path.getsize(recorder.mcap_path) == size
    with open(os.path.join(recorder.bag_path, 'metadata.yaml')) as stream:
        info = bag_format.yaml.safe_load(stream)
    assert info['rosbag2_bagfile_information']['message_count'] == len(first)
