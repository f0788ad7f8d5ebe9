"""
``cable-balance-replay --replan`` on recordings shaped as the node makes them.

The bags are written here with the mcap writer in the recorder's conventions
(`bag_samples.write_mcap`): a four-cable robot whose parameters the bag records (the
``cable_balance_planner.parameters`` Metadata record) and change halfway, a burst with a
dropped request whose status comes before those of the requests queued earlier, malformed
requests, a slack-rejected plan and a request not planned at shutdown. The statuses are
built with the node's own status builders (`ros.messages`), the plans with `plan`.
"""

import os
import subprocess
import sys

from bag_samples import goal_pose, INPUTS, NS, OUTPUTS, plan_messages, plan_request
from bag_samples import sample_plans, stamp_of, write_mcap, write_recording
from cable_balance_planner.core.planning import config
from cable_balance_planner.core.planning.pipeline import plan
from cable_balance_planner.ros import messages, replay
import pytest
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ANCHORS = [-1.0, -1.0, 1.6, 1.1, -0.9, 1.5, 1.0, 1.0, 1.7, -0.9, 1.1, 1.5]
S, G1, G2, G3, G4 = [0.3, -0.2, 0.9], [-0.2, 0.3, 0.5], [0.2, 0.2, 0.8], [0.0, -0.3, 0.7], \
    [0.1, 0.1, 0.6]
DROPPED = 'request dropped: 1 requests are already waiting (parameter queue_size)'
MALFORMED = 'bad request: plan_request must have exactly 2 points (start at time_from_start 0, ' \
    'goal at tf), got 1'


def node_params(**changes):
    """Return the node's flat parameters (all of them, as the node has them), changed."""
    params = {name: default for name, (default, _) in config.ALL_PARAMETERS.items()}
    params.update({'robot.anchors': ANCHORS, 'robot.mass': 2.5, 'queue_size': 1,
                   'start_position': S})
    params.update({k.replace('__', '.'): v for k, v in changes.items()})
    return params


def parameters_record(params):
    return ('metadata', config.PARAMETERS_METADATA,
            {config.PARAMETERS_KEY: config.params_to_yaml(params)})


def status(t, request_id, topic, level, text, values=None):
    header = Header(stamp=stamp_of(t), frame_id='world')
    values = {'request_id': request_id, 'request_topic': topic, **(values or {})}
    return ('message', NS + 'plan_status', messages.plan_status(header, level, text, values), t)


def planned(t, request_id, topic, result):
    """Return the entries of a successful plan: its outputs, then its OK status."""
    entries = [('message', name, msg, t) for name, msg in plan_messages(result, t).items()]
    return entries + [status(t, request_id, topic, 'OK', 'planned',
                             messages.result_values(result))]


def request(topic, msg, t):
    return ('message', NS + topic, msg, t)


@pytest.fixture(scope='module')
def four_cable():
    """Plans of the four-cable robot: mass 2.5 kg, then 3 kg after a parameter change."""
    light = config.config_from_params({k: v for k, v in node_params().items()
                                       if k.startswith(('robot.', 'solver.'))})
    heavy = config.config_from_params({k: v for k, v in node_params(robot__mass=3.0).items()
                                       if k.startswith(('robot.', 'solver.'))})
    kw = dict(compare=False, **light.options.__dict__)
    out = {'a': plan(S, G1, 1.2, robot=light.robot, **kw),
           'b': plan(G1, G2, 1.0, robot=light.robot, **kw),
           'c': plan(G2, G3, 1.0, robot=heavy.robot, **kw),       # queued over the change
           'd': plan(G3, G4, 1.0, robot=heavy.robot, **kw)}       # after the change
    assert all(r.success for r in out.values())
    return out


def node_bag(path, plans, doctor=None):
    """
    Write the recording of one node run; return its path.

    Requests 1-3 arrive in a burst (queue_size 1): 3 is dropped at once, its status is
    recorded before those of 1 and 2; 4 is malformed; the parameters change (mass 3 kg)
    while 5 waits; 6 comes after the change; 7 is slack-rejected, 8 outside the workspace,
    9 not planned at shutdown.
    """
    t = 1_700_000_000_000_000_000
    ms = 1_000_000
    one_point = MultiDOFJointTrajectory()
    one_point.points = plan_request(S, G1, 1.0, t).points[:1]
    slack = messages.result_values(plans['a'])
    entries = [
        parameters_record(node_params()),
        request('plan_request', plan_request(S, G1, 1.2, t), t),
        request('plan_request', plan_request(G1, G2, 1.0, t), t + ms),
        request('plan_request', plan_request(G2, S, 1.0, t), t + 2 * ms),
        status(t + 2 * ms, 3, 'plan_request', 'ERROR', DROPPED),
        request('plan_request', one_point, t + 3 * ms),
        status(t + 3 * ms, 4, 'plan_request', 'ERROR', MALFORMED),
        *planned(t + 100 * ms, 1, 'plan_request', plans['a']),
        *planned(t + 200 * ms, 2, 'plan_request', plans['b']),
        request('goal_pose', goal_pose(G3, t + 250 * ms), t + 250 * ms),
        parameters_record(node_params(robot__mass=3.0)),
        *planned(t + 300 * ms, 5, 'goal_pose', plans['c']),
        request('goal_pose', goal_pose(G4, t + 400 * ms), t + 400 * ms),
        *planned(t + 500 * ms, 6, 'goal_pose', plans['d']),
        request('plan_request', plan_request(S, G1, 1.2, t), t + 600 * ms),
        status(t + 600 * ms, 7, 'plan_request', 'ERROR', 'plan not published: cable_2 '
               'slack (parameter reject_slack_plans)', slack),
        request('goal_pose', goal_pose([9.0, 9.0, 0.5], t), t + 700 * ms),
        status(t + 700 * ms, 8, 'goal_pose', 'ERROR', 'bad request: goal (9, 9, 0.5) is '
               "outside the workspace: (x, y) must lie inside the anchors' horizontal hull"),
        request('plan_request', plan_request(G4, S, 1.0, t), t + 800 * ms),
        status(t + 800 * ms, 9, 'plan_request', 'ERROR', 'not planned: the node shut down'),
    ]
    if doctor is not None:
        entries = doctor(entries)
    return write_mcap(path / 'run_0.mcap', entries)


ROWS = [
    ('1', 'plan_request', 'ok'),
    ('2', 'plan_request', 'ok'),
    ('3', 'plan_request', 'skipped: dropped (queue full)'),
    ('4', 'plan_request', 'rejected as a bad request: not re-planned'),
    ('5', 'goal_pose', 'ok'),
    ('6', 'goal_pose', 'ok'),
    ('7', 'plan_request', 'skipped: planned, not published (slack cable)'),
    ('8', 'goal_pose', 'rejected as a bad request: not re-planned'),
    ('9', 'plan_request', 'skipped: not planned (shutdown)'),
]
SUMMARY = ('9 requests: 4 ok, 0 differ; not compared: dropped 1, bad request 2, '
           'not published (slack) 1, shutdown 1')


def _rows(out):
    lines = out.splitlines()
    assert lines[0].split()[:3] == ['#', 'request', 'mode']
    rows = []
    for line in lines[1:-1]:
        k, name, *_ = line.split()
        result = next(word for word in ROW_WORDS if line.rstrip().endswith(word))
        rows.append((k, name, result))
    return rows, lines[-1]


ROW_WORDS = sorted({r for _, _, r in ROWS} | {'DIFF: objective, counterweights',
                                              'DIFF: objective'}, key=len, reverse=True)


def test_replan_pairs_by_request_id_and_uses_the_recorded_parameters(tmp_path, four_cable,
                                                                     capsys):
    bag = node_bag(tmp_path, four_cable)
    assert replay.main(['--replan', bag]) == 0
    captured = capsys.readouterr()
    rows, summary = _rows(captured.out)
    assert rows == ROWS and summary == SUMMARY
    assert captured.err == ''
    lines = captured.out.splitlines()
    assert '[' + ' '.join(f'{m:.4f}' for m in four_cable['c'].counterweights) + ']' in lines[5]


def test_config_overrides_the_recorded_parameters_with_a_warning(tmp_path, four_cable,
                                                                 capsys):
    bag = node_bag(tmp_path, four_cable)
    light = tmp_path / 'light.yaml'
    light.write_text(config.params_to_yaml(node_params()))
    assert replay.main(['--replan', bag, '--config', str(light)]) == 1
    captured = capsys.readouterr()
    assert captured.err == (f'cable-balance-replay: warning: --config {light} differs from '
                            'the parameters recorded in the bag (robot.mass); re-planning '
                            'with --config\n')
    rows, summary = _rows(captured.out)
    assert [r[2] for r in rows[4:6]] == ['DIFF: objective, counterweights'] * 2
    assert summary.startswith('9 requests: 2 ok, 2 differ;')


def test_config_equal_to_the_recording_gives_no_warning(tmp_path, four_cable, capsys):
    bag = node_bag(tmp_path, four_cable, doctor=lambda entries: [
        e for e in entries if e[0] != 'metadata' or 'mass: 3.0' not in e[2]['yaml']])
    light = tmp_path / 'light.yaml'
    light.write_text(config.params_to_yaml(node_params()))
    assert replay.main(['--replan', bag, '--config', str(light)]) == 1   # 5 and 6: 3 kg
    assert capsys.readouterr().err == ''


def test_the_parameters_in_force_when_the_request_came_are_used(tmp_path, four_cable,
                                                                capsys):
    """Without the change record, requests 5 and 6 (planned at 3 kg) differ."""
    bag = node_bag(tmp_path, four_cable, doctor=lambda entries: [
        e for e in entries if e[0] != 'metadata' or 'mass: 3.0' not in e[2]['yaml']])
    assert replay.main(['--replan', bag]) == 1
    rows, _ = _rows(capsys.readouterr().out)
    assert [r[2] for r in rows] == [r for _, _, r in ROWS[:4]] + [
        'DIFF: objective, counterweights'] * 2 + [r for _, _, r in ROWS[6:]]


def test_pairing_by_order_would_be_wrong(tmp_path, four_cable, capsys):
    """A doctored objective of request 2 shows on row 2, not on a neighbour."""
    def doctor(entries):
        for entry in entries:
            if entry[0] == 'message' and entry[1] == NS + 'plan_status':
                values = entry[2].status[0].values
                if values[0].value == '2':
                    for kv in values:
                        if kv.key == 'objective':
                            kv.value = repr(float(kv.value) * 1.01)
        return entries

    assert replay.main(['--replan', node_bag(tmp_path, four_cable, doctor)]) == 1
    rows, summary = _rows(capsys.readouterr().out)
    assert rows[1] == ('2', 'plan_request', 'DIFF: objective')
    assert [r for r in rows if r[2].startswith('DIFF')] == [rows[1]]
    assert summary.startswith('9 requests: 3 ok, 1 differ;')


def test_bag_without_parameters_falls_back_to_the_paper_robot_with_a_warning(tmp_path,
                                                                             capsys):
    recorder, _ = write_recording(tmp_path, sample_plans())
    assert replay.main(['--replan', recorder.bag_path]) == 0
    captured = capsys.readouterr()
    assert captured.err == ('cable-balance-replay: warning: the bag records no parameters '
                            "(recorded by an older node); re-planning with the paper's robot "
                            'and the default solver options (give --config)\n')
    assert captured.out.splitlines()[-1] == '4 requests: 3 ok, 0 differ; not compared: ' \
        'rejected 1'


def test_unreadable_parameters_record_is_reported_and_ignored(tmp_path, capsys):
    plans = sample_plans()
    t = 1_700_000_000_000_000_000
    bag = write_mcap(tmp_path / 'x.mcap', [
        ('metadata', config.PARAMETERS_METADATA, {'yaml': '/**:\n  ros__parameters:\n'
                                                          '    robot: {mas: 3.0}\n'}),
        request('goal_pose', goal_pose([0.2, 0.3, 0.9], t), t),
        *planned(t + 1, 1, 'goal_pose', plans[0])])
    assert replay.main(['--replan', bag]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0] == ('cable-balance-replay: warning: config recorded parameters #1: unknown '
                      'parameter robot.mas (did you mean robot.mass?); record ignored')
    assert err[1].startswith('cable-balance-replay: warning: the bag records no parameters')


def test_every_topic_is_declared_in_the_sample_writer():
    assert set(INPUTS) | set(OUTPUTS) >= {replay.PLAN_STATUS, replay.GOAL_POSE}


# --- without the ros extra -----------------------------------------------------------------

@pytest.fixture
def no_ros(tmp_path):
    """Return an environment whose rclpy fails to import, as without the 'ros' extra."""
    fake = tmp_path / 'fake'
    (fake / 'rclpy').mkdir(parents=True)
    (fake / 'rclpy' / '__init__.py').write_text(
        "raise ModuleNotFoundError(\"No module named 'rclpy'\", name='rclpy')\n")
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(fake), ROOT]))


@pytest.mark.parametrize('args, what', [(['--replan'], '--replan'), ([], 'playing a bag')])
def test_missing_ros_extra_is_one_line_exit_2(tmp_path, no_ros, args, what):
    recorder, _ = write_recording(tmp_path, sample_plans())
    proc = subprocess.run([sys.executable, '-m', 'cable_balance_planner.ros.replay', *args,
                           recorder.bag_path], capture_output=True, text=True, timeout=60,
                          env=no_ros)
    assert (proc.returncode, proc.stdout, proc.stderr) == (
        2, '', f'cable-balance-replay: error: {what} needs the ROS 2 Python packages '
               "(rclpy): pip install 'cable_balance_planner[ros]'\n")


def test_help_without_the_ros_extra(no_ros):
    proc = subprocess.run([sys.executable, '-m', 'cable_balance_planner.ros.replay', '--help'],
                          capture_output=True, text=True, timeout=60, env=no_ros)
    assert proc.returncode == 0 and proc.stderr == ''
    assert proc.stdout.startswith('usage: cable-balance-replay')


# --- a fresh recording of the real node ----------------------------------------------------

def test_replan_passes_on_a_fresh_recording_of_the_node(tmp_path):
    """
    A four-cable robot, a burst with dropped requests, a malformed one, a parameter change.

    No --config: the bag's parameters records give the robot and the changed mass.
    """
    from planner_client import goal_pose as pose_msg, NodeProcess, PlannerClient
    from planner_client import plan_request as request_msg, rclpy_context

    params = tmp_path / 'four.yaml'
    params.write_text(config.params_to_yaml({
        'robot.anchors': ANCHORS, 'robot.mass': 2.5, 'queue_size': 1, 'start_position': S,
        'compare': False}))
    node = NodeProcess('--params-file', str(params), '-p', f'record_dir:={tmp_path / "rec"}')
    try:
        with rclpy_context() as context:
            client = PlannerClient(context)
            try:
                assert client.wait_ready(120), node.output()
                for a, b in ((S, G1), (G1, G2), (G2, G3), (G3, S)):
                    client.pubs['plan_request'].publish(request_msg(a, b, 1.0))
                malformed = request_msg(S, G1, 1.0)
                malformed.points = malformed.points[:1]
                client.pubs['plan_request'].publish(malformed)
                assert client.spin_until(lambda: len(client.received['plan_status']) >= 5,
                                         120), node.output()
                assert all(r.successful for r in client.set_parameters({'robot.mass': 3.0}))
                client.pubs['goal_pose'].publish(pose_msg(G4))
                assert client.spin_until(lambda: len(client.received['plan_status']) >= 6,
                                         120), node.output()
            finally:
                client.destroy()
    finally:
        assert node.stop() == 0, node.output()
    (bag,) = (tmp_path / 'rec').iterdir()
    proc = subprocess.run([sys.executable, '-m', 'cable_balance_planner.ros.replay',
                           '--replan', str(bag)], capture_output=True, text=True, timeout=300)
    assert (proc.returncode, proc.stderr) == (0, ''), proc.stdout
    lines = proc.stdout.splitlines()[1:-1]
    assert [line.split()[1] for line in lines] == ['plan_request'] * 5 + ['goal_pose']
    assert lines[0].endswith(' ok') and lines[-1].endswith(' ok')     # 4 cables; then 3 kg
    assert lines[4].endswith(' rejected as a bad request: not re-planned')
    dropped = sum(line.endswith(' skipped: dropped (queue full)') for line in lines)
    assert dropped >= 2 and all(line.endswith((' ok', 'dropped (queue full)'))
                                for line in lines[:4])
    last = proc.stdout.splitlines()[-1]
    assert last.startswith(f'6 requests: {6 - dropped - 1} ok, 0 differ; not compared: ')
