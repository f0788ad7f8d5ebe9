"""
Issue 23 against the offline programs: bounded sizes, quiet pipes and Ctrl-C, readable bags.

The installed console scripts as processes, with the attacks of the issue (or smaller ones
with the same effect): each refusal is one line on stderr and exit code 2, before any work.
"""

import os
import signal
import subprocess
import time

from cable_balance_planner.ros import replay
from cable_balance_planner.ros.bag_format import LIBRARY, message_definition, PROFILE
from mcap.writer import Writer
from planner_client import check_installed_copy, executable
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import String

PLAN = ['--start', '0.5', '-0.3', '1.1', '--goal', '0.2', '0.3', '0.9', '--no-compare']
ONE_MOVE = 'tasks:\n  - {name: a, waypoints: [[0.5, -0.3, 1.1], [0.2, 0.3, 0.9]], times: [1.0]}\n'


@pytest.fixture(scope='module', autouse=True)
def installed():
    check_installed_copy()


def _run(name, *args, timeout=120, **kwargs):
    return subprocess.run([executable(name), *args], capture_output=True, text=True,
                          timeout=timeout, **kwargs)


@pytest.mark.parametrize('args, message', [
    (['--final-time', '1e300'], 'final_time must be at most 3600 s, got 1e+300'),
    (['--final-time', '1', '--samples', '1000000000000'],
     '--samples must be from 2 to 1000000, got 1000000000000'),
])
def test_plan_refuses_overflow_and_huge_sizes_in_one_line(args, message):
    done = _run('cable-balance-plan', *PLAN, *args)
    assert (done.returncode, done.stdout, done.stderr) == (
        2, '', f'cable-balance-plan: error: {message}\n')


@pytest.mark.parametrize('workload, message', [
    ('tasks:\n  - {name: a, waypoints: [[0.5, -0.3, 1.1], [0.2, 0.3, 0.9]], '
     'times: [1.0e300]}\n', "task 'a': times[0] must be at most 3600 s, got 1e+300"),
    ('workload: {moves: 1000000000, final_time: [0.8, 1.5]}\n',
     'workload: at most 10000 moves in all (tasks and random moves), got 1000000000'),
    ('workload: {moves: 2, final_time: [0.8, 1.5], seed: -1}\n',
     'workload: seed must be an integer >= 0, got -1'),
    ('workload: {moves: 2, final_time: [0.8, 1.0e300]}\n',
     'workload: final_time must be [min, max] with 0 < min <= max <= 3600 s, got [0.8, '
     '1e+300]'),
])
def test_design_refuses_unbounded_workloads_in_one_line(tmp_path, workload, message):
    path = tmp_path / 'w.yaml'
    path.write_text(workload)
    done = _run('cable-balance-design', str(path))
    assert (done.returncode, done.stdout, done.stderr) == (
        2, '', f'cable-balance-design: error: {message}\n')


def test_design_workers_beyond_the_cpus_refused_at_once(tmp_path):
    """--workers 100000 forked thousands of processes (17 GB, load average 1000)."""
    path = tmp_path / 'w.yaml'
    path.write_text(ONE_MOVE)
    cpus = len(os.sched_getaffinity(0))
    done = _run('cable-balance-design', str(path), '--workers', '100000')
    assert (done.returncode, done.stdout, done.stderr) == (
        2, '', f'cable-balance-design: error: --workers must be from 1 to {cpus} (the CPUs '
        'of this machine), got 100000\n')


def test_design_broken_pipe_is_quiet(tmp_path):
    path = tmp_path / 'w.yaml'
    path.write_text(ONE_MOVE)
    process = subprocess.Popen([executable('cable-balance-design'), '--json', '--quiet',
                                '--workers', '1', str(path)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE)
    assert len(process.stdout.read(10)) == 10
    process.stdout.close()          # as `| head -c 10`
    stderr = process.stderr.read().decode()
    assert process.wait(120) == 141
    assert 'Traceback' not in stderr and stderr == ''


@pytest.mark.parametrize('workers', ['1', '2'])
def test_design_ctrl_c_exits_130_without_traceback_and_ends_the_pool(tmp_path, workers):
    """Ctrl-C printed a traceback; with --workers 1 it had not exited 30 s after it."""
    path = tmp_path / 'w.yaml'
    path.write_text('workload: {moves: 400, final_time: [0.8, 1.5], seed: 3}\n')
    process = subprocess.Popen([executable('cable-balance-design'), str(path), '--workers',
                                workers], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    try:
        first = process.stderr.readline()       # the first round of solves has begun
        assert first.startswith('cable-balance-design: '), first
        time.sleep(0.5)
        os.killpg(process.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
        rc = process.wait(30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    stderr = first + process.stderr.read()
    assert rc == 130, stderr
    assert 'Traceback' not in stderr and 'KeyboardInterrupt' not in stderr, stderr
    # nothing of the pool is left running in the process group
    deadline = time.monotonic() + 10.0
    while True:
        try:
            os.killpg(process.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, 'pool processes still running'
        time.sleep(0.1)


# Replay: bags it cannot read for what they are ------------------------------------------

def _bag_of_strings(folder, topic):
    """Write a bag directory whose one channel `topic` holds std_msgs/msg/String."""
    folder.mkdir()
    path = folder / f'{folder.name}_0.mcap'
    with open(path, 'wb') as stream:
        writer = Writer(stream)
        writer.start(profile=PROFILE, library=LIBRARY)
        encoding, text = message_definition('std_msgs/msg/String')
        schema = writer.register_schema('std_msgs/msg/String', encoding, text.encode())
        channel = writer.register_channel(topic, 'cdr', schema, {})
        writer.add_message(channel, 1, serialize_message(String(data='hello')), 1)
        writer.finish()
    return path


@pytest.mark.parametrize('topic, message', [
    ('/cable_balance_planner/goal_pose', 'not a recording of the planner node: '
     '/cable_balance_planner/goal_pose holds std_msgs/msg/String, not '
     'geometry_msgs/msg/PoseStamped'),
    ('/chatter', 'not a recording of the planner node: none of its request topics '
     '(/cable_balance_planner/goal_pose, /cable_balance_planner/plan_request) is in the bag '
     '(it holds /chatter)'),
])
def test_replan_refuses_a_bag_of_another_kind(tmp_path, capsys, topic, message):
    _bag_of_strings(tmp_path / 'bag', topic)
    assert replay.main(['--replan', str(tmp_path / 'bag')]) == 2
    out, err = capsys.readouterr()
    assert (out, err) == ('', f'cable-balance-replay: error: {message}\n')


def test_repair_of_a_bare_mcap_file_writes_nothing_outside(tmp_path, capsys):
    path = _bag_of_strings(tmp_path / 'bag', '/chatter')
    bare = tmp_path / 'bare.mcap'
    os.replace(path, bare)
    before = sorted(os.listdir(tmp_path))
    assert replay.main(['--repair', str(bare)]) == 2
    assert sorted(os.listdir(tmp_path)) == before          # no metadata.yaml beside it
    err = capsys.readouterr().err
    assert err.startswith(f'cable-balance-replay: error: {bare} is an MCAP file outside a '
                          'bag directory') and err.count('\n') == 1
    # in its own bag directory the same file is repaired
    assert replay.main(['--repair', str(tmp_path / 'bag')]) == 2    # (no MCAP file now)
    os.replace(bare, path)
    assert replay.main(['--repair', str(path)]) == 0
    assert os.path.exists(tmp_path / 'bag' / 'metadata.yaml')


def test_replan_with_repair_is_refused(tmp_path):
    _bag_of_strings(tmp_path / 'bag', '/chatter')
    done = _run('cable-balance-replay', '--replan', '--repair', str(tmp_path / 'bag'))
    assert (done.returncode, done.stdout) == (2, '')
    assert done.stderr == ('cable-balance-replay: error: --replan and --repair cannot be '
                           'used together (the repair writes the bag and exits)\n')
    assert not os.path.exists(tmp_path / 'bag' / 'metadata.yaml')


def test_published_line_says_when_a_replay_stopped_early():
    assert replay.published_line(3, 10, 2, True) == (
        'cable-balance-replay: published 3 messages on 2 topics (stopped early: 10 were '
        'scheduled)')
    assert replay.published_line(10, 10, 2, False) == (
        'cable-balance-replay: published 10 messages on 2 topics')
